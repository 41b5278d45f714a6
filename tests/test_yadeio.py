"""Cells to YADE scenes and back: forces, shifts and conventions survive; bad scenes are refused."""
import math
import os
import subprocess
import sys

import numpy as np
import pytest

from yade_fe2 import structure, yadeio
from yade_fe2.cell import Material
from yade_fe2.errors import CellFormatError, InputError


def _canonical(cell):
    """Contacts as a dict keyed by (i, j, shift) with i < j (swapping keeps fn, ft)."""
    c = cell.contacts
    out = {}
    for k in range(len(c)):
        i, j, s = int(c.i[k]), int(c.j[k]), tuple(int(x) for x in c.shift[k])
        if i > j:
            i, j, s = j, i, (-s[0], -s[1])
        out[(i, j, s)] = (c.fn[k], c.ft[k], bool(c.bonded[k]))
    return out


def _with_shear_forces(cell, seed=0):
    cell = cell.copy()
    rng = np.random.default_rng(seed)
    c = cell.contacts
    c.ft = rng.uniform(-0.5, 0.5, len(c)) * cell.material.tan_phi * -c.fn
    cell.rotations = rng.uniform(-0.3, 0.3, cell.n_grains)
    cell.strain = np.array([1e-4, -2e-4, 3e-5])
    return cell


def test_round_trip_file(packed30, tmp_path):
    cell = _with_shear_forces(packed30)
    path = str(tmp_path / "cell.yade.gz")
    info = yadeio.export_scene(cell, path)
    assert info["missing"] == 0 and info["extra"] == 0
    back = yadeio.import_scene(path)
    np.testing.assert_array_equal(back.radii, cell.radii)
    np.testing.assert_allclose(back.centres, cell.centres, rtol=0, atol=1e-15)
    np.testing.assert_allclose(back.hsize, cell.hsize, rtol=1e-15)
    np.testing.assert_allclose(back.rotations, cell.rotations, atol=1e-12)
    np.testing.assert_allclose(back.strain, cell.strain, atol=1e-15)
    assert back.material == cell.material
    assert back.provenance["generator"] == cell.provenance["generator"]
    a, b = _canonical(cell), _canonical(back)
    assert a.keys() == b.keys()
    scale = np.abs(cell.contacts.fn).max()
    for key in a:
        assert a[key][0] == pytest.approx(b[key][0], abs=1e-12 * scale)
        assert a[key][1] == pytest.approx(b[key][1], abs=1e-12 * scale)
    np.testing.assert_allclose(structure.love_stress(back), structure.love_stress(cell), rtol=1e-10, atol=1e-6)


def test_conventions_against_yade(lattice):
    """A compressed hex lattice: YADE's own forces (kn × overlap) give our fn < 0, and our
    Love–Weber stress equals YADE's getStress rescaled to area × thickness."""
    r, overlap = 0.25e-3, 1e-6
    mat = Material()
    cell = lattice("hex", 6, 6, r, fn=0.0, spacing=2 * r - overlap, material=mat)
    cell.contacts.fn[:] = 0.0  # let YADE compute the forces: unlisted forces are not imposed
    yadeio.scene_from_cell(cell)
    yadeio.run_steps(1)  # a second step: YADE recomputes the normal forces from the overlaps
    back = yadeio.cell_from_scene()
    assert len(back.contacts) == 3 * 36
    np.testing.assert_allclose(back.contacts.fn, -mat.kn * overlap, rtol=1e-6)
    np.testing.assert_allclose(back.contacts.ft, 0.0, atol=1e-12)
    import yade.wrapper as yw

    phys = [i.phys for i in yw.Omega().interactions if i.isReal]
    assert {p.kn for p in phys} == {mat.kn} and {p.ks for p in phys} == {mat.kt}
    np.testing.assert_allclose([p.tangensOfFrictionAngle for p in phys], mat.tan_phi, rtol=1e-12)
    ours = structure.love_stress(back)
    np.testing.assert_allclose(yadeio.stress_from_scene(mat.thickness), ours, rtol=1e-9, atol=1e-6)
    assert ours[0] < 0 and ours[0] == pytest.approx(ours[1], rel=1e-9)


def test_cohesive_round_trip(packed30, tmp_path):
    cell = packed30.copy()
    cell.material = Material(cohesion=0.05)
    cell.contacts.bonded[:] = True
    cell.contacts.bonded[::3] = False
    yadeio.scene_from_cell(cell)
    import yade.wrapper as yw

    phys = [i.phys for i in yw.Omega().interactions if i.isReal]
    assert all(type(p).__name__ == "CohFrictPhys" for p in phys)
    # constant stiffness whatever the radii (one material per disk, young = kn/r)
    np.testing.assert_allclose([p.kn for p in phys], cell.material.kn, rtol=1e-12)
    np.testing.assert_allclose([p.ks for p in phys], cell.material.kt, rtol=1e-12)
    path = str(tmp_path / "coh.yade.gz")
    yadeio.export_scene(cell, path)
    back = yadeio.import_scene(path)
    a, b = _canonical(cell), _canonical(back)
    assert {k: v[2] for k, v in a.items()} == {k: v[2] for k, v in b.items()}
    assert back.material.cohesion == 0.05


def test_exported_scene_runs_in_yade(packed30, tmp_path):
    """``yade -n -x script`` loads the scene and runs 10 steps; the stress stays at p0."""
    path = tmp_path / "cell.yade.gz"
    yadeio.export_scene(packed30, str(path))
    script = tmp_path / "run.py"
    script.write_text(
        "O.load(%r)\nO.run(10, True)\n"
        "H = O.cell.hSize\n"
        "s = utils.getStress(H[0,0]*H[1,1]*1e-3)\n"
        "print('RESULT', O.iter, len(O.bodies), s[0,0], s[1,1])\n" % str(path)
    )
    env = dict(os.environ, OMP_NUM_THREADS="1")
    out = subprocess.run(["yade", "-n", "-x", str(script)], capture_output=True, text=True, timeout=120, env=env, cwd=tmp_path)
    line = [x for x in out.stdout.splitlines() if x.startswith("RESULT")]
    assert line, out.stdout + out.stderr
    _, it, nb, sxx, syy = line[0].split()
    assert int(it) == 11 and int(nb) == 30
    assert float(sxx) == pytest.approx(-0.2e6, rel=0.02) and float(syy) == pytest.approx(-0.2e6, rel=0.02)


def test_non_periodic_scene_refused(tmp_path):
    yw, yutils, _ = yadeio._yade()
    O = yw.Omega()
    O.reset()
    O.bodies.append(yutils.sphere((0, 0, 0), 1e-3))
    path = str(tmp_path / "open.yade.gz")
    O.save(path, True)
    with pytest.raises(InputError, match="not periodic"):
        yadeio.import_scene(path)


def test_3d_scene_refused(tmp_path):
    yw, yutils, mne = yadeio._yade()
    O = yw.Omega()
    O.reset()
    O.periodic = True
    O.cell.hSize = mne.Matrix3(1e-2, 0, 0, 0, 1e-2, 0, 0, 0, 1e-2)
    O.bodies.append([yutils.sphere((1e-3, 1e-3, z), 1e-3) for z in (1e-3, 5e-3)])
    with pytest.raises(InputError, match="one plane"):
        yadeio.cell_from_scene()


def test_unreadable_files(tmp_path):
    with pytest.raises(CellFormatError, match="does not exist"):
        yadeio.import_scene(str(tmp_path / "missing.yade.gz"))
    bad = tmp_path / "bad.yade.gz"
    bad.write_text("not a scene")
    with pytest.raises(CellFormatError, match="cannot read"):
        yadeio.import_scene(str(bad))


def test_too_small_cell_refused(lattice):
    with pytest.raises(InputError, match="too small"):
        yadeio.scene_from_cell(lattice("square", 2, 2, 0.2e-3))


def test_critical_timestep_is_stable(packed30):
    """The default step keeps an undisturbed packed cell at rest (no blow-up in 2000 steps)."""
    yadeio.scene_from_cell(packed30, damping=0.0)
    yadeio.run_steps(2000)
    s = yadeio.stress_from_scene(packed30.material.thickness)
    assert s[0] == pytest.approx(-0.2e6, rel=0.05)
    assert math.isfinite(s[2])


def test_plain_python_removes_yades_temporary_folder_at_exit():
    """YADE's Omega makes /tmp/yade-XXXXXX in every process; only its launcher removed it, so
    each plain-Python run (tests, workers, studies) left one behind."""
    code = ("import os, yade_fe2.yadeenv as e; y = e.import_yade(); "
            "d = os.path.dirname(y.Omega().tmpFilename()); print(d, os.path.isdir(d))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         env=dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path)))
    folder, existed = out.stdout.split()[-2:]
    assert folder.startswith("/tmp/yade-") and existed == "True"
    assert not os.path.exists(folder)


if __name__ == "__main__":
    sys.exit(pytest.main([__file__]))

"""GEM element tests of one cell: mixed control held, equilibrium and Coulomb limits of the saved
states, symmetric stress, consolidation to a pressure, bitwise resume, failures kept out of the
curve, command line."""
import csv
import json
import os
import pickle
import subprocess
import sys

import numpy as np
import pytest
from conftest import StopTest, csv_without_wall_time, stop_after

from yade_fe2 import curves, elementtests
from yade_fe2.cell import Cell
from yade_fe2.cli import main
from yade_fe2.errors import ConvergenceError, InputError
from yade_fe2.gem import GemCell, SolverOptions, equilibrium_residual

TOL = 1e-8


@pytest.fixture(scope="session")
def cell50_file(cell50, tmp_path_factory):
    path = str(tmp_path_factory.mktemp("cells") / "cell50.npz")
    cell50.save(path)
    return path


@pytest.fixture(scope="module")
def biax(cell50, tmp_path_factory):
    out = str(tmp_path_factory.mktemp("biax"))
    return elementtests.biaxial(cell50, axial_strain=0.01, steps=10, out=out)


def csv_rows(path):
    with open(path, newline="") as f:
        return list(csv.reader(f))


def full_love_stress(cell):
    """Unsymmetrised Love–Weber tensor (1/V) Σ f ⊗ l."""
    c = cell.contacts
    l = cell.branch_vectors()
    n = l / np.linalg.norm(l, axis=1)[:, None]
    t = np.column_stack([-n[:, 1], n[:, 0]])
    f = c.fn[:, None] * n + c.ft[:, None] * t
    return f.T @ l / cell.volume


def saved_cell(result):
    with open(result["files"]["checkpoint"], "rb") as f:
        return pickle.load(f)["gem"].cell()


def assert_coulomb(cell, rtol=1e-9):
    c, m = cell.contacts, cell.material
    limit = m.tan_phi * np.abs(c.fn) + np.where(c.bonded, m.cohesion, 0.0)
    assert np.all(np.abs(c.ft) <= limit * (1 + rtol) + 1e-15 * np.abs(c.fn).max())
    assert np.all(c.fn <= 0) or m.cohesion > 0  # cohesionless: no tension


def test_biaxial_lateral_stress_held_in_every_row(biax, cell50):
    c, s = biax["curve"], biax["summary"]
    s3 = s["lateral_stress"]
    assert s3 == pytest.approx(-cell50.provenance["stress"][0], rel=1e-12)  # default: the cell's -σxx
    assert np.max(np.abs(c["sxx"] + s3)) / s3 <= 1e-6
    assert np.max(np.abs(c["sxy"])) / s3 <= 1e-6
    assert c["stress_ratio"][0] == pytest.approx(1.0, abs=1e-6)  # isotropic start
    assert np.all(c["residual"] <= TOL)
    assert s["max_residual"] <= TOL
    assert -c["eyy"][-1] == pytest.approx(0.01, rel=1e-12)
    assert np.all(np.diff(-c["eyy"]) > 0)
    # hardening from the isotropic state, lateral expansion
    assert c["stress_ratio"].max() > 1.5 and c["exx"][-1] > 0
    assert s["completed"] and s["steps_done"] == 10


def test_biaxial_initial_moduli_dense_start(biax):
    c, s = biax["curve"], biax["summary"]
    # the fit window of biaxial_summary holds the origin and the 5 small steps
    assert np.count_nonzero(-c["eyy"] <= 2.5e-4) == 6
    assert s["young"] > 0 and 0 < s["poisson"] < 0.5
    # the secant fit over the small steps agrees with the exact initial tangent (nothing slides yet)
    assert s["young"] == pytest.approx(s["young_tangent"], rel=0.03)
    assert s["poisson"] == pytest.approx(s["poisson_tangent"], rel=0.05)


def test_biaxial_files(biax):
    files = biax["files"]
    rows = csv_rows(files["csv"])
    assert tuple(rows[0]) == curves.NAMES
    assert len(rows) == 12  # header, initial state, 10 steps
    back = curves.read_curve(files["csv"])
    for n in curves.NAMES:
        np.testing.assert_array_equal(back[n], biax["curve"][n])
    assert os.path.getsize(files["png"]) > 1000
    with open(files["json"]) as f:
        assert json.load(f)["steps_done"] == 10


def test_saved_cell_equilibrium_coulomb_symmetric_stress(biax):
    cell = saved_cell(biax)
    assert_coulomb(cell)
    assert equilibrium_residual(cell) <= 10 * TOL  # independent check of the stored forces
    s = full_love_stress(cell)
    p = -0.5 * (s[0, 0] + s[1, 1])
    # symmetric by moment balance of every grain, up to the overlaps δ of the branch vectors:
    # skew = -(1/V) Σ δ ft; with lever arms r_i + r_j (contact points) it vanishes
    c = cell.contacts
    d = np.linalg.norm(cell.branch_vectors(), axis=1)
    overlap = cell.radii[c.i] + cell.radii[c.j] - d
    assert abs((s[1, 0] - s[0, 1]) + np.sum(overlap * c.ft) / cell.volume) <= 1e-9 * p
    assert abs(np.sum((cell.radii[c.i] + cell.radii[c.j]) * c.ft)) / cell.volume <= 1e-6 * p
    assert abs(s[1, 0] - s[0, 1]) <= 1e-3 * p
    last = biax["curve"]
    np.testing.assert_allclose([s[0, 0], s[1, 1], 0.5 * (s[0, 1] + s[1, 0])],
                               [last["sxx"][-1], last["syy"][-1], last["sxy"][-1]], rtol=0, atol=1e-6 * p)
    # some contacts slide after 1 % axial strain: the limit is reached, not just respected
    m = cell.material
    at_limit = np.abs(cell.contacts.ft) >= (1 - 1e-6) * m.tan_phi * np.abs(cell.contacts.fn)
    assert at_limit.any()


def test_resume_is_bitwise(cell50, tmp_path):
    full, part = str(tmp_path / "full"), str(tmp_path / "part")
    kw = dict(axial_strain=0.006, steps=6)
    elementtests.biaxial(cell50, out=full, **kw)

    with pytest.raises(StopTest):
        elementtests.biaxial(cell50, out=part, progress=stop_after(3), **kw)
    assert len(csv_rows(os.path.join(part, "gem_biaxial.csv"))) == 5
    # a crash between the checkpoint and the CSV leaves a stale row: resume rewrites the CSV
    with open(os.path.join(part, "gem_biaxial.csv"), "a") as f:
        f.write("3,garbage\n")
    res = elementtests.biaxial(cell50, out=part, resume=True, **kw)
    assert res["summary"]["resumed"] and res["summary"]["steps_done"] == 6
    a = csv_without_wall_time(os.path.join(full, "gem_biaxial.csv"))
    b = csv_without_wall_time(os.path.join(part, "gem_biaxial.csv"))
    assert len(a) == len(b) == 8
    assert a == b  # identical text: bitwise floats


def test_checkpoints_at_the_interval_the_end_and_an_early_stop(cell50, tmp_path, monkeypatch):
    written = []
    save = elementtests._atomic_pickle
    monkeypatch.setattr(elementtests, "_atomic_pickle", lambda obj, path: (written.append(obj["state"]["k"]),
                                                                          save(obj, path)))
    monkeypatch.setattr(elementtests, "CHECKPOINT_INTERVAL", 1e9)
    kw = dict(axial_strain=0.006, steps=6)
    elementtests.biaxial(cell50, out=str(tmp_path / "a"), **kw)
    assert written == [0, 6]  # the start and the last step

    written.clear()
    with pytest.raises(StopTest):
        elementtests.biaxial(cell50, out=str(tmp_path / "b"), progress=stop_after(3), **kw)
    assert written == [0, 3]  # the stop saves the last committed step
    monkeypatch.setattr(elementtests, "CHECKPOINT_INTERVAL", 0.0)
    written.clear()
    elementtests.biaxial(cell50, out=str(tmp_path / "c"), **kw)
    assert written == list(range(7))


def test_resume_refuses_another_run(cell50, tmp_path):
    out = str(tmp_path)
    elementtests.biaxial(cell50, axial_strain=0.002, steps=2, out=out)
    with pytest.raises(InputError, match="another run.*axial_strain"):
        elementtests.biaxial(cell50, axial_strain=0.003, steps=2, out=out, resume=True)
    with pytest.raises(InputError, match="resume"):
        elementtests.biaxial(cell50, axial_strain=0.002, steps=2, resume=True)
    # a finished run resumes to the same result without new steps
    res = elementtests.biaxial(cell50, axial_strain=0.002, steps=2, out=out, resume=True)
    assert res["summary"]["completed"] and res["steps"] and len(res["curve"]["step"]) == 3


def test_failed_step_stops_keeps_converged_rows_and_resumes(cell50, tmp_path, monkeypatch):
    out = str(tmp_path)
    real = GemCell.step
    calls = {"n": 0}

    def failing(self, de, mask=(False, False, False), target=None):
        if mask == (True, False, True):  # biaxial steps only, not the consolidation
            calls["n"] += 1
            if calls["n"] == 3:
                raise ConvergenceError("no equilibrium (injected)", residual=0.5, state=None)
        return real(self, de, mask, target)

    monkeypatch.setattr(GemCell, "step", failing)
    with pytest.raises(ConvergenceError, match=r"step 3 of 4 \(axial strain 0.025 % -> .*injected") as info:
        elementtests.biaxial(cell50, axial_strain=0.01, steps=4, out=out)
    err = info.value
    assert err.residual == 0.5 and err.step == 3
    assert err.result["summary"]["steps_done"] == 2 and not err.result["summary"]["completed"]
    rows = csv_rows(os.path.join(out, "gem_biaxial.csv"))
    assert len(rows) == 4  # header, initial state, 2 converged steps
    assert all(float(r[curves.NAMES.index("residual")]) <= TOL for r in rows[1:])
    monkeypatch.setattr(GemCell, "step", real)
    res = elementtests.biaxial(cell50, axial_strain=0.01, steps=4, out=out, resume=True)
    ref = elementtests.biaxial(cell50, axial_strain=0.01, steps=4, out=str(tmp_path / "ref"))
    assert csv_without_wall_time(res["files"]["csv"]) == csv_without_wall_time(ref["files"]["csv"])


def test_real_solver_failure_is_reported(cell50, tmp_path):
    """A 5 % strain step with no halving and few iterations cannot converge: the test stops at
    step 1 with its strain in the message, and writes no unconverged row."""
    opts = SolverOptions(max_iter=3, max_cuts=0)
    try:
        res = elementtests.biaxial(cell50, axial_strain=0.05, steps=1, options=opts, out=str(tmp_path))
    except ConvergenceError as err:
        assert "step 1 of 1" in str(err) and "5 %" in str(err)
        rows = csv_rows(os.path.join(str(tmp_path), "gem_biaxial.csv"))
        assert len(rows) == 2
    else:  # the solver managed: then the row must be converged
        assert res["summary"]["max_residual"] <= TOL


def test_consolidate_reaches_pressure(cell50, tmp_path):
    res = elementtests.consolidate(cell50, 4e5, steps=3, out=str(tmp_path))
    c = res["curve"]
    assert c["sxx"][-1] == pytest.approx(-4e5, rel=1e-7) and c["syy"][-1] == pytest.approx(-4e5, rel=1e-7)
    assert abs(c["sxy"][-1]) <= 1e-7 * 4e5
    assert np.all(np.diff(c["p"]) > 0) and np.all(np.diff(c["ev"]) > 0)  # compresses
    assert c["void_ratio"][-1] < c["void_ratio"][0]
    assert np.all(c["residual"] <= TOL)
    assert_coulomb(res["gem"].cell())


@pytest.mark.parametrize("normal_stress", [None, 2e5])
def test_shear(cell50, normal_stress):
    res = elementtests.shear(cell50, gamma=0.01, steps=6, normal_stress=normal_stress)
    c, s = res["curve"], res["summary"]
    assert np.all(c["exx"] == 0)
    assert c["gxy"][-1] == pytest.approx(0.01, rel=1e-12)
    if normal_stress is None:
        assert np.all(c["eyy"] == 0)  # constant volume
    else:
        assert np.max(np.abs(c["syy"] + normal_stress)) <= 1e-6 * normal_stress
    assert s["shear_modulus"] > 0 and s["peak_shear_ratio"] > 0.2
    assert s["shear_modulus"] == pytest.approx(s["shear_modulus_tangent"], rel=0.05)
    assert np.all(c["residual"] <= TOL)
    assert_coulomb(res["gem"].cell())


def test_strain_schedule():
    e = elementtests.strain_schedule(0.1, 100)
    assert len(e) == 101 and e[0] == 0 and e[-1] == 0.1 and np.all(np.diff(e) > 0)
    assert np.count_nonzero(e <= 2.5e-4) == 6
    assert np.allclose(np.diff(e)[5:], np.diff(e)[5])
    assert np.allclose(np.diff(elementtests.strain_schedule(1e-4, 4)), 2.5e-5)  # uniform is dense enough


def test_drained_tangent():
    C = np.array([[3.0, 1.0, 0.0], [1.0, 3.0, 0.0], [0.0, 0.0, 1.0]])
    de, ds = elementtests.drained_tangent(C, 1, [0, 2])
    assert de[0] == pytest.approx(-1 / 3) and ds[0] == pytest.approx(0) and ds[1] == pytest.approx(3 - 1 / 3)


@pytest.mark.parametrize("kwargs, message", [
    (dict(axial_strain=0.0), "axial_strain"), (dict(axial_strain=-0.01), "axial_strain"),
    (dict(steps=-1), "steps"), (dict(steps=0), "steps"), (dict(steps=2.5), "steps"),
    (dict(lateral_stress=-1e5), "lateral_stress"), (dict(options={"tol": 2.0}), "tolerance"),
])
def test_bad_inputs(cell50, kwargs, message):
    with pytest.raises(InputError, match=message):
        elementtests.biaxial(cell50, **kwargs)


def test_cli_consolidate_json_and_save(cell50_file, tmp_path, capsys):
    saved = str(tmp_path / "c3.npz")
    code = main(["cell", "consolidate", "--cell", cell50_file, "--pressure", "3e5", "--out", str(tmp_path),
                 "--save-cell", saved, "--json", "--quiet"])
    assert code == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["final_p"] == pytest.approx(3e5, rel=1e-7) and summary["pressure_error"] < 1e-7
    cell = Cell.load(saved)
    s = full_love_stress(cell)
    assert s[0, 0] == pytest.approx(-3e5, rel=1e-7) and s[1, 1] == pytest.approx(-3e5, rel=1e-7)
    assert_coulomb(cell)
    assert equilibrium_residual(cell) <= 10 * TOL


def test_cli_biaxial_json_last_line(cell50_file, tmp_path):
    """A real process: progress on stderr, the JSON summary as the last line of stdout."""
    out = str(tmp_path / "b")
    proc = subprocess.run(
        [sys.executable, "-m", "yade_fe2", "cell", "biaxial", "--cell", cell50_file, "--axial-strain", "0.004",
         "--steps", "4", "--out", out, "--json"],
        capture_output=True, text=True, env=dict(os.environ, OMP_NUM_THREADS="1"), timeout=300)
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout.strip().splitlines()[-1])
    for key in ("young", "poisson", "peak_stress_ratio", "peak_friction_deg", "wall_time", "iterations"):
        assert np.isfinite(summary[key])
    assert "step 4/4" in proc.stderr
    assert os.path.exists(os.path.join(out, "gem_biaxial.csv")) and os.path.exists(os.path.join(out, "gem_biaxial.png"))


@pytest.mark.parametrize("argv, message", [
    (["biaxial", "--cell", "missing.npz"], "does not exist"),
    (["biaxial", "--steps", "-3"], "--steps"),
    (["biaxial", "--axial-strain", "0"], "--axial-strain"),
    (["biaxial", "--axial-strain=-0.1"], "--axial-strain"),
    (["biaxial", "--lateral-stress=-2e5"], "--lateral-stress"),
    (["consolidate", "--pressure", "0"], "--pressure"),
    (["shear", "--gamma", "0"], "--gamma"),
])
def test_cli_bad_input_exit_2(cell50_file, tmp_path, capsys, argv, message):
    if "--cell" not in argv:
        argv = argv[:1] + ["--cell", cell50_file] + argv[1:]
    code = main(["cell"] + argv + ["--out", str(tmp_path), "--quiet"])
    assert code == 2
    err = capsys.readouterr().err
    assert "yade-fe2: error:" in err and message in err


def test_gem_refresh_after_packing_keeps_current_yade_scene(cell50):
    """pack_cell / dem.biaxial rebuild YADE's current scene; the collider's private scene must
    survive it, or its refresh would run in (and wipe) the current scene."""
    from yade_fe2 import yadeio
    from yade_fe2.collider import candidate_pairs

    yadeio.scene_from_cell(cell50)
    yw, _, _ = yadeio._yade()
    O = yw.Omega()
    n = len(O.bodies)
    candidate_pairs(cell50.hsize, cell50.centres, cell50.radii, 1e-5)
    yadeio.scene_from_cell(cell50)  # resets the current scene only
    candidate_pairs(cell50.hsize, cell50.centres, cell50.radii, 1e-5)
    assert len(O.bodies) == n == cell50.n_grains


def test_biaxial_reports_loss_of_ellipticity(biax):
    """Every step's tangent is tested for a shear band; the summary gives the first loss."""
    log, s = biax["steps"], biax["summary"]
    ell = np.array([l["ellipticity"] for l in log])
    assert s["min_ellipticity"] == ell.min()
    assert 0.5 < ell[0] <= 1.0                 # the sticking packing is close to isotropic
    assert ell[5:].min() < 0.5 * ell[0]        # sliding contacts soften it towards a band
    lost = np.flatnonzero(ell <= 0)
    if lost.size:
        k = int(lost[0]) + 1
        assert s["ellipticity_lost_step"] == k
        assert s["ellipticity_lost_axial_strain"] == pytest.approx(-biax["curve"]["eyy"][k])
        assert 0.0 <= s["band_angle_at_loss"] == log[k - 1]["band_angle"] <= 90.0
    else:
        assert s["ellipticity_lost_step"] is None and s["band_angle_at_loss"] is None


def test_cli_biaxial_text_reports_ellipticity(cell50_file, tmp_path, capsys):
    assert main(["cell", "biaxial", "--cell", cell50_file, "--axial-strain", "0.004", "--steps", "4",
                 "--out", str(tmp_path / "b"), "--quiet"]) == 0
    out = capsys.readouterr().out
    # 0.4 % is well before the first loss of ellipticity of these cells (1.3-2 %)
    assert "the tangent stays elliptic (smallest indicator 0." in out

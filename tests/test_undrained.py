"""Undrained (constant-volume) biaxial tests of one cell, GEM and YADE DEM: the volume held, the
initial shear modulus against the exact tangent and the drained moduli, GEM against DEM on the
same packing, a dense cell dilating and a loose one liquefying in both, the command line."""
import json
import subprocess
import sys

import numpy as np
import pytest
from conftest import StopTest, csv_without_wall_time, stop_after

from yade_fe2 import dem, elementtests
from yade_fe2.errors import InputError

TOL = 1e-8


@pytest.fixture(scope="module")
def gem_dense(cell50, tmp_path_factory):
    return elementtests.undrained(cell50, axial_strain=0.01, steps=12, out=str(tmp_path_factory.mktemp("und")))


@pytest.fixture(scope="module")
def dem_dense(cell50):
    return dem.undrained(cell50, axial_strain=0.01, inertial_number=1e-4, n_records=40)


def test_volume_held_exactly_shear_strain_zero_equilibrium(gem_dense):
    c, s = gem_dense["curve"], gem_dense["summary"]
    assert s["completed"] and s["steps_done"] == 12
    assert np.max(np.abs(c["ev"])) < 1e-12          # the area, step after step
    assert np.all(c["gxy"] == 0.0)
    assert np.all(c["residual"] <= TOL)
    assert c["eyy"][-1] == pytest.approx(-0.01, rel=1e-12)
    assert c["exx"][0] == 0.0 and np.all(np.diff(c["exx"]) > 0)  # the lateral extension


def test_initial_shear_modulus_against_tangent_and_drained_moduli(cell50, gem_dense):
    s = gem_dense["summary"]
    b = elementtests.biaxial(cell50, axial_strain=0.002, steps=8)["summary"]
    g_drained = b["young"] / (2.0 * (1.0 + b["poisson"]))  # isotropic elasticity
    assert s["shear_modulus"] == pytest.approx(s["shear_modulus_tangent"], rel=0.08)
    assert s["shear_modulus"] == pytest.approx(g_drained, rel=0.08)


def test_dense_cell_dilates_p_rises(gem_dense):
    s = gem_dense["summary"]
    assert s["final_p"] > 1.2 * s["initial_p"]
    assert s["min_p"] >= 0.999 * s["initial_p"]
    assert s["liquefied_axial_strain"] is None
    assert s["peak_q_axial_strain"] == pytest.approx(0.01)  # still hardening at 1 %


def test_gem_against_yade_dem_on_the_same_packing(gem_dense, dem_dense):
    g, d = gem_dense["curve"], dem_dense["curve"]
    assert np.max(np.abs(d["ev"])) < 1e-6  # DEM's velocity gradient keeps the area too
    for e in (0.0025, 0.005, 0.01):
        qg, qd = (np.interp(e, -c["eyy"], c["q"]) for c in (g, d))
        pg, pd = (np.interp(e, -c["eyy"], c["p"]) for c in (g, d))
        assert qd == pytest.approx(qg, rel=0.02), e
        assert pd == pytest.approx(pg, rel=0.01), e
    assert dem_dense["summary"]["shear_modulus"] == pytest.approx(gem_dense["summary"]["shear_modulus"], rel=0.05)


def test_loose_cell_liquefies_in_gem_and_dem(loose50):
    g = elementtests.undrained(loose50, axial_strain=0.04, steps=40)["summary"]
    d = dem.undrained(loose50, axial_strain=0.04, inertial_number=1e-4, n_records=40)["summary"]
    for s in (g, d):
        assert s["liquefied_axial_strain"] is not None and s["liquefied_axial_strain"] < 0.04
        assert s["min_p"] <= 0.05 * s["initial_p"]
        assert s["peak_q"] < 0.5 * s["initial_p"]     # a low undrained strength before the collapse
        assert s["peak_q_axial_strain"] < s["liquefied_axial_strain"]
    assert g["completed"]


@pytest.mark.parametrize("kwargs, message", [
    ({"axial_strain": 0.0}, "axial_strain"), ({"pressure": -1.0}, "pressure"), ({"steps": 0}, "steps"),
])
def test_bad_inputs(cell50, kwargs, message):
    args = dict(axial_strain=0.01, steps=4)
    args.update(kwargs)
    with pytest.raises(InputError, match=message):
        elementtests.undrained(cell50, **args)


def test_dem_bad_pressure(cell50):
    with pytest.raises(InputError, match="pressure"):
        dem.undrained(cell50, 0.01, pressure=-2e5)


def test_cli_cell_and_dem_undrained(cell50, tmp_path):
    path = str(tmp_path / "cell.npz")
    cell50.save(path)
    out = {}
    for tool, extra in (("cell", ["--steps", "6", "--quiet"]), ("dem", ["--inertial-number", "1e-3", "--records", "20"])):
        p = subprocess.run([sys.executable, "-m", "yade_fe2", tool, "undrained", "--cell", path, "--axial-strain",
                            "0.005", "--pressure", "2e5", "--out", str(tmp_path / tool), "--json", *extra],
                           capture_output=True, text=True, timeout=300)
        assert p.returncode == 0, p.stderr
        out[tool] = json.loads(p.stdout.strip().splitlines()[-1])
        assert (tmp_path / tool / f"{'gem' if tool == 'cell' else 'dem'}_undrained.png").stat().st_size > 0
    for s in out.values():
        assert s["initial_p"] == pytest.approx(2e5, rel=2e-3)
        assert s["max_ev"] < 1e-6
    assert out["dem"]["peak_q"] == pytest.approx(out["cell"]["peak_q"], rel=0.05)


def test_consolidates_to_another_initial_pressure(cell50):
    g = elementtests.undrained(cell50, axial_strain=0.002, steps=4, pressure=3e5)
    d = dem.undrained(cell50, 0.002, pressure=3e5, inertial_number=1e-3, n_records=20)
    assert g["summary"]["initial_p"] == pytest.approx(3e5, rel=1e-8)   # GEM's stress-driven steps, to tol
    assert d["summary"]["initial_p"] == pytest.approx(3e5, rel=5e-3)   # DEM's servo, to its 2e-3
    assert g["summary"]["preparation_steps"] >= 1
    assert g["curve"]["q"][0] < 1e-6 * 3e5                               # isotropic at the start


def test_resume_is_bitwise_and_refuses_another_run(loose50, tmp_path):
    """On the loose cell, whose steps relax and collapse, a stopped test resumed from its
    checkpoint gives the uninterrupted curve to the last bit; another pressure is refused."""
    full, part = str(tmp_path / "full"), str(tmp_path / "part")
    kw = dict(axial_strain=0.02, steps=10)
    elementtests.undrained(loose50, out=full, **kw)

    with pytest.raises(StopTest):
        elementtests.undrained(loose50, out=part, progress=stop_after(6), **kw)
    res = elementtests.undrained(loose50, out=part, resume=True, **kw)
    assert res["summary"]["resumed"] and res["summary"]["steps_done"] == 10
    rows = [csv_without_wall_time(f"{d}/gem_undrained.csv") for d in (full, part)]
    assert len(rows[0]) == 12 and rows[0] == rows[1]
    with pytest.raises(InputError, match="another run"):
        elementtests.undrained(loose50, out=part, resume=True, pressure=3e5, **kw)

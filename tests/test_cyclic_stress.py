"""Stress-controlled cyclic undrained tests of one cell by GEM (``elementtests.cyclic_stress``):
the shear stress on its wave at every row with the volume held, the strain path it found
replayed strain-controlled to the same stresses, and by YADE DEM to the same targets, YADE
DEM's own stress-controlled test on the same packings, the elastic range against the exact
tangent,
a loose cell flowing and the strain criterion, resume, the command line and bad input."""
import json
import subprocess
import sys

import numpy as np
import pytest
from conftest import StopTest, csv_without_wall_time, stop_after

from yade_fe2 import curves, dem, elementtests
from yade_fe2.errors import InputError
from yade_fe2.gem import GemCell

TOL = 1e-8


@pytest.fixture(scope="module")
def axial(cell50, tmp_path_factory):
    return elementtests.cyclic_stress(cell50, 0.2, cycles=2, steps_per_cycle=16,
                                      out=str(tmp_path_factory.mktemp("cycs")))


@pytest.mark.parametrize("shear", ["axial", "simple"])
def test_shear_stress_follows_its_wave_at_constant_volume(cell50, axial, shear):
    res = axial if shear == "axial" else elementtests.cyclic_stress(cell50, 0.2, cycles=2, steps_per_cycle=16,
                                                                    shear="simple")
    c, s = res["curve"], res["summary"]
    assert s["completed"] and s["steps_done"] == 32 and s["cycles_done"] == 2 and s["liquefaction_criterion"] is None
    tau, gamma = curves.cyclic_shear(c, shear)
    wave = curves.cyclic_path(0.2 * s["pressure"], 2, 16, "simple")
    assert np.max(np.abs(tau[1:] - wave[1:])) <= 1e-6 * s["pressure"]
    assert s["max_stress_error"] == pytest.approx(np.max(np.abs(tau[1:] - wave[1:])) / s["pressure"], rel=1e-12)
    assert np.max(np.abs(c["ev"])) < 1e-12 and np.all(c["residual"] <= TOL)
    assert gamma[4] > 0 and gamma[12] < 0  # compression (positive γxy) first
    if shear == "simple":
        np.testing.assert_allclose(c["exx"], c["eyy"], rtol=0, atol=1e-15)
    else:
        assert np.all(c["gxy"] == 0.0)
    cyc = s["cycles"][0]
    assert cyc["stress_ratio_amplitude"] == pytest.approx(0.2, rel=1e-5) and 0.0 < cyc["damping_ratio"] < 0.3
    assert s["trials"] >= 32 and s["trials_per_step"] < 5


def test_the_strain_path_found_replayed_strain_controlled_gives_the_same_stresses(cell50, axial):
    """Each step is the strain-controlled step of the driven strain it found: the rows' strain
    increments, stepped from the same consolidated state, give the rows' stresses again."""
    c = axial["curve"]
    p0 = axial["summary"]["pressure"]
    gem = GemCell(cell50)
    elementtests._consolidation(gem, [-p0, -p0, 0.0], None, "replay")
    strain = np.stack([c["exx"], c["eyy"], c["gxy"]], axis=1)
    stress = np.stack([c["sxx"], c["syy"], c["sxy"]], axis=1)
    np.testing.assert_allclose(gem.stress, stress[0], rtol=0, atol=1e-9 * p0)
    for k in range(1, len(strain)):
        r = gem.step(strain[k] - strain[k - 1])
        np.testing.assert_allclose(r.stress, stress[k], rtol=0, atol=1e-6 * p0)


@pytest.mark.parametrize("shear", ["axial", "simple"])
def test_yade_dem_along_the_strain_path_found_meets_the_stress_targets(cell50, axial, shear):
    """YADE's dynamic DEM on the same packing, driven through the strains GEM found
    (``dem.constant_volume_path``): its τ is on GEM's targets within 2 % of τa, and p within 0.2 %."""
    g = axial if shear == "axial" else elementtests.cyclic_stress(cell50, 0.2, cycles=2, steps_per_cycle=16,
                                                                  shear="simple")
    d = dem.constant_volume_path(cell50, g["curve"]["eyy" if shear == "axial" else "gxy"], shear=shear,
                                 inertial_number=1e-4)
    p0 = g["summary"]["pressure"]
    assert len(d["curve"]["p"]) == 33 and d["summary"]["shear"] == shear and np.max(np.abs(d["curve"]["ev"])) < 1e-6
    tau = [curves.cyclic_shear(c, shear)[0] for c in (g["curve"], d["curve"])]
    assert np.max(np.abs(tau[1] - tau[0])) < 0.02 * 0.2 * p0
    assert np.max(np.abs(d["curve"]["p"] - g["curve"]["p"])) < 2e-3 * p0
    with pytest.raises(InputError, match="path must be"):
        dem.constant_volume_path(cell50, [0.0, 1e-3, 1e-3])
    with pytest.raises(InputError, match="shear must be one of"):
        dem.constant_volume_path(cell50, [0.0, 1e-3], shear="torsion")


def test_gem_against_yade_dem_both_stress_controlled(cell50, loose50, axial):
    """YADE DEM's own stress-controlled test (``dem.cyclic_stress``: the strain rate reversed
    where τ reaches its targets) on the same packings: the dense cell's loops (γa, G, r_u) within
    2 % of GEM's, and the loose cell at τa/p0 = 0.15 flows in the same cycle in both."""
    d = dem.cyclic_stress(cell50, 0.2, cycles=2, points_per_cycle=16, inertial_number=1e-4)["summary"]
    g = axial["summary"]
    assert d["cycles_done"] == 2 and d["liquefaction_criterion"] is None and d["max_stress_error"] < 5e-3
    for cg, cd in zip(g["cycles"], d["cycles"]):
        assert cd["gamma_amplitude"] == pytest.approx(cg["gamma_amplitude"], rel=0.02)
        assert cd["shear_modulus"] == pytest.approx(cg["shear_modulus"], rel=0.02)
        assert abs(cd["ru_end"] - cg["ru_end"]) < 0.002
    gl = elementtests.cyclic_stress(loose50, 0.15, cycles=3, steps_per_cycle=16)["summary"]
    dl = dem.cyclic_stress(loose50, 0.15, cycles=3, points_per_cycle=16, inertial_number=1e-4)["summary"]
    assert gl["liquefaction_criterion"] == dl["liquefaction_criterion"] == "flow"
    assert int(gl["liquefaction_cycle"]) == int(dl["liquefaction_cycle"]) == 1
    with pytest.raises(InputError, match="stress_ratio"):
        dem.cyclic_stress(cell50, 1.5)
    with pytest.raises(InputError, match="strain_limit"):
        dem.cyclic_stress(cell50, 0.2, strain_limit=0.0)


def test_elastic_range_matches_the_exact_tangent(cell50):
    """At τa/p0 = 1e-5 every contact sticks: the loops close on the tangent's G, with no
    damping and no pore pressure, in both shears."""
    for shear in ("axial", "simple"):
        s = elementtests.cyclic_stress(cell50, 1e-5, cycles=2, steps_per_cycle=8, shear=shear,
                                       stress_tol=1e-9)["summary"]
        for c in s["cycles"]:
            assert c["shear_modulus"] == pytest.approx(s["shear_modulus_tangent"], rel=1e-5)
            assert abs(c["damping_ratio"]) < 1e-5 and abs(c["ru_end"]) < 1e-8
        assert s["trials_per_step"] <= 2.0


def test_a_loose_cell_flows_and_a_strain_limit_ends_a_test(loose50):
    """Above the loose cell's strength (τa/p0 = 0.15) τ levels off short of its target within the
    second cycle: flow, which ends the test. Below it (0.12) the cell shakes down, and a double
    amplitude strain limit of 0.2 % is met in the first cycle; without the stop the test goes
    on and keeps that first liquefaction."""
    s = elementtests.cyclic_stress(loose50, 0.15, cycles=5, steps_per_cycle=40)["summary"]
    assert s["liquefaction_criterion"] == "flow" and 0.25 < s["liquefaction_cycle"] < 2.0
    assert s["stopped_at_liquefaction"] and s["steps_done"] == round(40 * s["liquefaction_cycle"])
    assert abs(s["flow_tau_reached"]) < 0.15 * s["pressure"] and s["max_stress_error"] <= 1e-6
    kw = dict(cycles=3, steps_per_cycle=40, strain_limit=2e-3)
    s = elementtests.cyclic_stress(loose50, 0.12, **kw)["summary"]
    assert s["liquefaction_criterion"] == "strain" and s["liquefaction_cycle"] < 1.0
    assert s["stopped_at_liquefaction"] and s["steps_done"] == round(40 * s["liquefaction_cycle"]) < 40
    on = elementtests.cyclic_stress(loose50, 0.12, stop_at_liquefaction=False, **kw)["summary"]
    assert on["completed"] and on["steps_done"] == 120 and not on["stopped_at_liquefaction"]
    assert on["liquefaction_cycle"] == s["liquefaction_cycle"]
    assert 0.0 < on["cycles"][-1]["ru_end"] < 0.2


def test_a_jump_across_the_target_snaps_is_cut_or_stops(tmp_path):
    """Where τ jumps across its target between two equilibria: on a loose 50-grain cell (seed 4)
    at τa/p0 = 0.12 the step ends in the equilibrium past it (a snap, listed, within snap_tol),
    every other row on target, until the cell flows; with snap_tol = 0 there is no snap, and
    halving the step's change of τ there ends in a flow, every row on target. On seed 2 the jump (5.5 to 18.4 kPa across 16.6) is too large to
    snap, and halving does not help: the test stops there, saying so, its rows kept; resumed, it
    stops there alike."""
    from yade_fe2.errors import ConvergenceError
    from yade_fe2.packing import pack_cell

    cell = pack_cell(50, seed=4, packing_friction_deg=30.0)
    res = elementtests.cyclic_stress(cell, 0.12, cycles=5, steps_per_cycle=40)
    s, c = res["summary"], res["curve"]
    assert s["snaps"] and 0 < s["max_snap_error"] <= 5e-3 and np.all(c["residual"] <= TOL)
    assert s["liquefaction_criterion"] == "flow" and s["liquefaction_cycle"] > s["snaps"][-1]["step"] / 40
    tau = curves.cyclic_shear(c)[0]
    wave = curves.cyclic_path(0.12 * s["pressure"], 5, 40, "simple")[:len(tau)]
    off = np.abs(tau - wave) / s["pressure"]
    for k in np.flatnonzero(off[1:] > 1e-6) + 1:  # a row off target ended in a snap at its own target
        (x,) = [x for x in s["snaps"] if x["step"] == k and x["tau_target"] == wave[k]]
        assert off[k] == pytest.approx(x["error"], rel=1e-9)
    for x in s["snaps"]:  # (a snap may end a sub-step, the row then on target)
        # past the target, in the sense the step drives τ
        assert (x["tau"] - x["tau_target"]) * (wave[x["step"]] - wave[x["step"] - 1]) > 0
    cut = elementtests.cyclic_stress(cell, 0.12, cycles=5, steps_per_cycle=40, snap_tol=0.0)["summary"]
    assert not cut["snaps"] and cut["max_stress_error"] <= 1e-6 and cut["liquefaction_criterion"] == "flow"
    assert cut["steps_done"] == s["snaps"][0]["step"] - 1
    loose2 = pack_cell(50, seed=2, packing_friction_deg=30.0)
    with pytest.raises(ConvergenceError, match="jumps across its target.*after 4 halvings") as err:
        elementtests.cyclic_stress(loose2, 0.12, cycles=5, steps_per_cycle=40, out=str(tmp_path))
    assert len(err.value.result["curve"]["p"]) == err.value.step
    # what the failed step's sub-steps recorded went with it: resumed, it fails alike
    with pytest.raises(ConvergenceError, match="jumps across its target") as again:
        elementtests.cyclic_stress(loose2, 0.12, cycles=5, steps_per_cycle=40, out=str(tmp_path), resume=True)
    assert again.value.step == err.value.step and str(again.value) == str(err.value)
    assert again.value.result["summary"]["snaps"] == err.value.result["summary"]["snaps"]


@pytest.mark.parametrize("outcome", ["fails", "flows"])
def test_a_step_that_fails_or_flows_leaves_the_records_of_the_step_before(cell50, monkeypatch, outcome):
    """Sub-steps of a step record the last tangent's slope and their snaps as they commit; where
    the step then fails or flows, those go with it (the checkpoint holds the state of the step
    before, so a resumed run retries the step from the same first guess)."""
    from yade_fe2.errors import ConvergenceError

    test = elementtests._CyclicStress(cell50, 0.2, 1, 8, None, None, None, None, False, 0.05, True, 0.05,
                                      "axial", 1e-6, 5e-3)
    gem, st = test._start()
    st["slope"], st["snaps"] = -1.0, [{"step": 1}]

    def sub_steps_then(gem_, start, target, k, st_, counts, depth):
        st_["slope"] = -2.0
        st_["snaps"].append({"step": k})
        if outcome == "fails":
            raise ConvergenceError("a sub-step failed")
        return None

    monkeypatch.setattr(test, "_reach", sub_steps_then)
    if outcome == "fails":
        with pytest.raises(ConvergenceError, match="a sub-step failed"):
            test.advance(gem, 2, st)
    else:
        assert test.advance(gem, 2, st) == (None, gem)
    assert st["slope"] == -1.0 and st["snaps"] == [{"step": 1}]


def test_resume_is_bitwise(cell50, tmp_path):
    full, part = str(tmp_path / "full"), str(tmp_path / "part")
    kw = dict(stress_ratio=0.25, cycles=1, steps_per_cycle=16)
    elementtests.cyclic_stress(cell50, out=full, **kw)
    with pytest.raises(StopTest):
        elementtests.cyclic_stress(cell50, out=part, progress=stop_after(9), **kw)
    res = elementtests.cyclic_stress(cell50, out=part, resume=True, **kw)
    assert res["summary"]["resumed"] and res["summary"]["steps_done"] == 16
    rows = [csv_without_wall_time(f"{d}/gem_cyclic_stress.csv") for d in (full, part)]
    assert len(rows[0]) == 18 and rows[0] == rows[1]
    with pytest.raises(InputError, match="another run"):
        elementtests.cyclic_stress(cell50, out=part, resume=True, **dict(kw, stress_ratio=0.2))


@pytest.mark.parametrize("kwargs, message", [
    ({"stress_ratio": 0.0}, "stress_ratio"), ({"stress_ratio": 1.5}, "stress_ratio"),
    ({"strain_limit": 0.0}, "strain_limit"), ({"stress_tol": 0.1}, "stress_tol"),
    ({"steps_per_cycle": 10}, "multiple of 4"), ({"shear": "torsion"}, "shear must be one of"),
])
def test_bad_inputs(cell50, kwargs, message):
    args = dict(stress_ratio=0.2, cycles=1, steps_per_cycle=8)
    args.update(kwargs)
    with pytest.raises(InputError, match=message):
        elementtests.cyclic_stress(cell50, **args)


def test_cli_stress_controlled_cyclic(cell50, tmp_path):
    path = str(tmp_path / "cell.npz")
    cell50.save(path)
    p = subprocess.run([sys.executable, "-m", "yade_fe2", "cell", "cyclic", "--cell", path, "--stress-ratio", "0.2",
                        "--cycles", "1", "--steps-per-cycle", "8", "--shear", "simple", "--out", str(tmp_path / "c"),
                        "--json", "--quiet"], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    s = json.loads(p.stdout.strip().splitlines()[-1])
    assert s["stress_ratio"] == 0.2 and s["shear"] == "simple" and s["cycles_done"] == 1
    assert s["liquefaction_criterion"] is None and s["max_stress_error"] <= 1e-6
    assert (tmp_path / "c" / "gem_cyclic_stress.png").stat().st_size > 0
    assert len((tmp_path / "c" / "gem_cyclic_stress_cycles.csv").read_text().splitlines()) == 2
    p = subprocess.run([sys.executable, "-m", "yade_fe2", "dem", "cyclic", "--cell", path, "--replay",
                        str(tmp_path / "c" / "gem_cyclic_stress.csv"), "--points-per-cycle", "8", "--shear", "simple",
                        "--out", str(tmp_path / "d"), "--json"], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    d = json.loads(p.stdout.strip().splitlines()[-1])
    assert d["cycles_done"] == 1 and d["replay"]["max_tau_difference_relative"] < 0.03
    assert d["pressure"] == pytest.approx(s["initial_p"], rel=1e-12)
    p = subprocess.run([sys.executable, "-m", "yade_fe2", "dem", "cyclic", "--cell", path, "--stress-ratio", "0.2",
                        "--cycles", "1", "--points-per-cycle", "8", "--shear", "simple", "--out", str(tmp_path / "e"),
                        "--json"], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    e = json.loads(p.stdout.strip().splitlines()[-1])
    assert e["stress_ratio"] == 0.2 and e["cycles_done"] == 1 and e["liquefaction_criterion"] is None
    assert e["cycles"][0]["gamma_amplitude"] == pytest.approx(s["cycles"][0]["gamma_amplitude"], rel=0.03)
    assert (tmp_path / "e" / "dem_cyclic_stress_cycles.csv").stat().st_size > 0
    p = subprocess.run([sys.executable, "-m", "yade_fe2", "cell", "cyclic", "--cell", path, "--stress-ratio", "0.2",
                        "--amplitude", "1e-3", "--out", str(tmp_path / "bad")], capture_output=True, text=True,
                       timeout=120)
    assert p.returncode == 2 and "not both" in p.stderr
    p = subprocess.run([sys.executable, "-m", "yade_fe2", "dem", "cyclic", "--cell", path, "--stress-ratio", "0.2",
                        "--amplitude", "1e-3", "--out", str(tmp_path / "bad")], capture_output=True, text=True,
                       timeout=120)
    assert p.returncode == 2 and "not both" in p.stderr

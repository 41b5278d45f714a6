"""A reduced run of the cell-level validation studies (validation/report.py --quick, smaller):
physics that could fail, and the report with its tables.

Packings are cached in validation/work/ (git-ignored), so a second run is faster; results and
the report go to a temporary folder.
"""
import os
import sys

import numpy as np
import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "validation"))



@pytest.fixture(scope="module")
def quick(tmp_path_factory):
    import report

    out = tmp_path_factory.mktemp("validation")
    path = report.main(["--quick", "--solver", "worktree", "--out", str(out / "REPORT_quick.md"), "--results", str(out),
                        "--structure-args", "--ns 50,100 --seeds 1,2",
                        "--particle-args", "--ns 50,100 --seeds 1,3",
                        "--spring-args", "--factors 0.5,1,2 --ratios 0.1,0.3,1"])
    import json

    def load(name, file):
        with open(out / name / file) as f:
            return json.load(f)

    return {"report": path, "structure": load("structure_study_quick", "cells.json"),
            "particles": load("particle_count_study_quick", "cells.json"),
            "springs": load("spring_study_quick", "results.json")}


def test_structure_at_02MPa(quick):
    cells = quick["structure"]["cells"]
    assert len(cells) == 4
    for c in cells:
        assert 0.14 <= c["void_ratio"] <= 0.20, c
        assert 3.9 <= c["coordination"] <= 4.5, c
        assert c["coordination_no_rattlers"] >= c["coordination"]
        assert 1.0 <= c["fabric_ratio"] < 1.25, c
        assert abs(c["p"] - 2e5) < 0.01 * 2e5


def test_biaxial_cells(quick):
    p = quick["particles"]
    assert p["references"]["young"] == 100
    assert len(p["cells"]) == 4
    for c in p["cells"]:
        # every test passes the modulus window (0.025 %), even one that fails later (reported)
        assert 30e6 < c["young"] < 60e6 and 0.05 < c["poisson"] < 0.3, c
        if c["failure"] is None or c["end_gamma"] >= 0.02:
            # dense cell at φ = 25°: σ1/σ3 near the peak, at γmax = 2 % before 1.6 % axial strain
            # (the lateral strain is dilative, so γmax = ε1 − ε3 runs ahead of the axial strain)
            assert 1.8 < c["ratio"] < 3.2 and c["axial_at_gamma"] < 0.016, c
    assert sum(c["failure"] is None or c["end_gamma"] >= 0.02 for c in p["cells"]) >= 2
    st = p["stats"]["50"]
    assert st["young"]["cov"] < 0.3
    with open(quick["report"]) as f:
        text = f.read()
    for c in p["cells"]:
        if c["failure"]:   # a failed test is in the per-cell table, not dropped
            assert f"| {c['N']} | {c['seed']} |" in text and ("FAILED at step" in text or "STOPPED" in text)


def test_springs(quick):
    s = quick["springs"]
    slope = s["fits"]["magnitude"]["200000.0"]["slope"]
    # E ∝ √(kn² + kt²)^slope: the paper's slope 1 for a fixed packing; the cell is repacked per spring
    # pair and softer springs pack denser (higher Z), which lowers the slope (0.83-0.90 measured)
    assert 0.75 < slope < 1.1, slope
    mag = [r for r in s["magnitude"] if r["sigma3"] == 2e5]
    E = [r["young"] for r in sorted(mag, key=lambda r: r["kn"])]
    assert np.all(np.diff(E) > 0)                                   # E grows with the stiffness
    rat = sorted((r for r in s["ratio"] if r["sigma3"] == 2e5), key=lambda r: r["kt"])
    nu = [r["poisson"] for r in rat]
    assert np.all(np.diff(nu) < 0), nu                              # ν falls with kt/kn
    nus = [r["poisson"] for r in mag]
    assert all(0.08 < v < 0.25 for v in nus), nus   # (its 25 % spread over repacked cells: see REPORT.md)


def test_report_written(quick):
    with open(quick["report"]) as f:
        text = f.read()
    for title in ("## 1. Cell structure", "## 2. Cell size", "## 3. Contact springs", "## 4. GEM against YADE DEM"):
        assert title in text
    assert text.count("| quantity | paper | ours |") >= 2 and "| claim | paper | ours |" in text
    assert "≈ 0.17" in text and "log-log" in text and ".png)" in text


def test_mohr_coulomb_fit_recovers_a_known_envelope():
    """The FE² study's fit of peak states: circles tangent to τ = c + σ tanφ give back c and φ."""
    import math

    from fe2_biaxial_study import mohr_coulomb

    c, phi = 0.05e6, math.radians(32.0)
    s3 = np.array([2e5, 3e5, 4e5])
    s1 = 2 * c * math.cos(phi) / (1 - math.sin(phi)) + s3 * (1 + math.sin(phi)) / (1 - math.sin(phi))
    fit = mohr_coulomb(s3, s1)
    assert fit["c"] == pytest.approx(c, rel=1e-9)
    assert fit["phi_deg"] == pytest.approx(32.0, rel=1e-9)


def test_classical_band_angles_from_a_curve():
    from localization_study import classical_angles

    g = np.linspace(0, 0.05, 11)
    curve = {"stress_ratio": np.full(11, 3.0), "gamma_max": g, "ev": 0.01 - 0.5 * g}
    a = classical_angles(curve, 5)
    # sin φ = (3 - 1)/(3 + 1) = 1/2 and sin ψ = 1/2: both 30°
    assert a["coulomb"] == pytest.approx(60.0) and a["roscoe"] == pytest.approx(60.0)
    assert a["arthur"] == pytest.approx(60.0)


def test_cells_lose_ellipticity_near_the_peak_at_a_granular_band_angle(tmp_path):
    """Quick localization study (two 50-grain cells to 3 %): the cell tangent admits a shear band
    by the first peak, at an angle between Roscoe's and Coulomb's (sands: Arthur's, in between)."""
    import localization_study

    out = localization_study.main(["--quick", "--results", str(tmp_path)])
    assert os.path.exists(os.path.join(out["results"], "localization.png"))
    for r in out["runs"]:
        assert r["lost_step"] is not None, r
        assert 0.005 < r["lost_strain"] <= r["peak_strain"] + 0.005 and r["lost_ratio"] > 0.85 * r["peak_ratio"], r
        assert r["roscoe"] - 5 <= r["band_angle"] <= r["coulomb"] + 5, r
        assert r["roscoe"] < r["coulomb"]


def test_fe2_trial_profile_classes_every_cell_trial(tmp_path):
    """The FE² trial profile (1x1 mesh of 50-grain cells, 2 steps) times and classes every cell
    trial: one first trial per point and step, a repeated trial per further macro iteration, and
    the classes' times add up to the cell time."""
    import fe2_trial_profile as prof

    res = prof.main(["--mesh", "1x1", "--steps", "2", "--grains", "50", "--results", str(tmp_path)])
    points, kinds = res["points"], res["by_kind"]
    assert points == 4 and res["failed"] == 0
    assert kinds["first"]["trials"] == points * res["steps"]
    repeated = kinds["large correction"]["trials"] + kinds["small correction"]["trials"]
    assert repeated == points * (sum(res["macro_iterations"]) - res["steps"])
    assert sum(k["ms_total"] for k in kinds.values() if k["trials"]) == pytest.approx(1e3 * res["cell_time"])
    assert sum(p["trials"] for p in res["per_step"]) == len(prof.TRIALS)
    routes = res["by_route"]
    assert sum(r["trials"] for r in routes.values()) == len(prof.TRIALS)
    assert sum(r["ms_total"] for r in routes.values() if r["trials"]) == pytest.approx(1e3 * res["cell_time"])
    assert 0 < res["cell_time"] < sum(res["step_times"])
    assert os.path.exists(tmp_path / "fe2_trial_profile.md")


def test_footing_study_places_fe2_against_prandtl(tmp_path):
    """Quick footing study (3x2 mesh, 30-grain cells, s/B = 0.05 in 5 steps): the footing pressure
    grows with the settlement and stays below the limit load at 5 % of B, and the reference N_q
    is Prandtl's for the cell's own peak friction angle."""
    import math

    import footing_study

    from yade_fe2.fe2.footing import prandtl_nq

    res = footing_study.main(["--quick", "--workers", "1", "--results", str(tmp_path)])
    run = res["runs"]["3x2"]
    assert run["failure"] is None and run["steps_done"] == 5
    assert 1.5 < run["max_pressure_ratio"] == run["pressure_ratio_at"]["0.05"]
    (ref,) = res["references"].values()
    r = res["cell_peak_stress_ratio"]
    assert ref["phi_deg"] == pytest.approx(math.degrees(math.asin((r - 1) / (r + 1))), rel=1e-12)
    assert ref["Nq"] == pytest.approx(prandtl_nq(ref["phi_deg"]), rel=1e-12)
    assert run["max_pressure_ratio"] < ref["Nq"]            # 5 % of B is far from the limit load
    assert os.path.exists(os.path.join(res["results"], "curves.png"))


def test_undrained_study_gem_against_dem_dense_and_loose(tmp_path):
    """Quick undrained study (50-grain cells, seed 1, 2 % in 20 steps, DEM at I = 1e-4): on the
    dense cell GEM and DEM agree on q to a few percent and the cell dilates; the loose cell
    contracts, losing mean stress in both."""
    import undrained_study

    res = undrained_study.main(["--quick", "--results", str(tmp_path)])
    assert res["dense_mean_dq"] < 0.03
    dense, loose = res["runs"]["dense_s1_n50"], res["runs"]["loose_s1_n50"]
    for label in ("GEM", "DEM I = 0.0001"):
        assert dense[label]["summary"]["final_p"] > 1.2 * dense[label]["summary"]["initial_p"]
        assert loose[label]["summary"]["min_p"] < 0.7 * loose[label]["summary"]["initial_p"]
        assert loose[label]["summary"]["peak_q"] < 0.5 * dense[label]["summary"]["peak_q"]
    for name in ("table.md", "paths_dense.png", "paths_loose.png"):
        assert os.path.exists(os.path.join(res["results"], name))


def test_liquefaction_study_flow_of_a_loose_cell_and_stress_on_target(tmp_path):
    """Quick liquefaction study (50-grain cells of seed 1): every row's τ on its target to 1e-6 p0
    at constant volume; the loose cell flows in its second cycle at τa/p0 = 0.15 and not at 0.1;
    the dense cell does not liquefy at 0.3; YADE DEM's stress-controlled test agrees."""
    import liquefaction_study

    res = liquefaction_study.main(["--quick", "--results", str(tmp_path)])
    assert res["max_stress_error_without_snaps"] <= 1e-6 and res["stopped"] == 0
    runs = {(r["kind"], r["csr"]): r for r in res["runs"]}
    assert runs[("loose", 0.15)]["criterion"] == "flow" and 1.0 < runs[("loose", 0.15)]["n_l"] < 2.0
    assert runs[("loose", 0.1)]["n_l"] is None and runs[("loose", 0.1)]["cycles_reached"] == 6
    assert runs[("dense", 0.3)]["n_l"] is None and all(r["max_ev"] < 1e-12 for r in res["runs"])
    # YADE DEM's own stress-controlled test on the same cells
    dem = {key: r["dem_stress"]["0.0001"] for key, r in runs.items()}
    assert dem[("loose", 0.15)]["criterion"] == "flow" and int(dem[("loose", 0.15)]["n_l"]) == 1
    for key in (("dense", 0.2), ("dense", 0.3)):
        assert dem[key]["n_l"] is None
        assert dem[key]["gamma_first"] == pytest.approx(runs[key]["gamma_first"], rel=0.02)
    for name in ("table.md", "table.json", "resistance.png"):
        assert os.path.exists(os.path.join(res["results"], name))


def test_cyclic_study_gem_against_dem_degradation_and_loose(tmp_path):
    """Quick cyclic study (50-grain cells, seed 1, DEM at I = 1e-4): on the dense cell GEM and DEM
    agree on G/Gmax, the modulus falls and the damping rises from ±0.01 % to ±0.1 %; the loose
    cell builds pore pressure cycle after cycle in both."""
    import cyclic_study

    res = cyclic_study.main(["--quick", "--results", str(tmp_path)])
    assert res["dense_max_dg"] < 0.01
    runs = {(r["kind"], r["amplitude"], r["run"]): r for r in res["runs"]}
    for label in ("GEM", "DEM I = 0.0001"):
        small, large = runs[("dense", 1e-4, label)], runs[("dense", 1e-3, label)]
        assert small["g_ratio_first"] > 0.99 > 0.95 > large["g_ratio_first"]
        assert large["damping_first"] > 0.01 > small["damping_first"]
        loose = runs[("loose", 4e-3, label)]
        assert loose["ru_last"] > loose["ru_first"] > 0.05
    assert res["threshold_amplitude"]["1"] == 1e-4
    for name in ("table.md", "degradation.png", "pore_pressure.png", "loops_dense.png", "loops_loose.png"):
        assert os.path.exists(os.path.join(res["results"], name))

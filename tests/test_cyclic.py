"""Strain-controlled cyclic undrained tests of one cell, GEM and YADE DEM, in axial and simple
shear: the strain path and the volume held, the elastic range against the exact tangent (no
damping, no pore pressure),
the modulus falling and the damping rising with the amplitude, GEM against DEM on the same
packing, a loose cell building pore pressure to the stop, the summary's loop figures on an
analytic loop, resume, the command line and bad input."""
import json
import math
import subprocess
import sys

import numpy as np
import pytest
from conftest import StopTest, csv_without_wall_time, stop_after

from yade_fe2 import curves, dem, elementtests
from yade_fe2.errors import InputError

TOL = 1e-8


@pytest.fixture(scope="module")
def dense():
    from yade_fe2.packing import pack_cell

    return pack_cell(50, seed=1)


@pytest.fixture(scope="module")
def gem_dense(dense, tmp_path_factory):
    return elementtests.cyclic(dense, amplitude=1e-3, cycles=2, steps_per_cycle=40,
                               out=str(tmp_path_factory.mktemp("cyc")))


def test_path_is_a_triangular_wave_compression_first():
    e = curves.cyclic_path(2e-3, 2, 8)
    assert len(e) == 17 and e[0] == 0.0 and e[-1] == 0.0
    assert e[2] == -2e-3 and e[6] == 2e-3 and e[10] == -2e-3
    assert np.allclose(np.abs(np.diff(e)), 1e-3)


def test_summary_of_an_analytic_loop():
    """An elliptic loop τ = τa sin(θ + δ), γ = γa sin θ: G = τa/γa only where δ = 0, and the
    damping ratio of its area π τa γa sin δ is sin(δ)/2; r_u from p."""
    n = 400
    theta = np.linspace(0.0, 2 * math.pi, n + 1)
    ga, ta, delta = 2e-3, 3e4, 0.2
    g, t = ga * np.sin(theta), ta * np.sin(theta + delta)
    p = 2e5 * (1.0 - 0.1 * theta / (2 * math.pi))
    curve = {"exx": 0.5 * g, "eyy": -0.5 * g, "sxx": t - p, "syy": -t - p, "p": p, "ev": np.zeros(n + 1)}
    s = curves.cyclic_summary(curve, n)
    c = s["cycles"][0]
    assert s["cycles_done"] == 1 and s["liquefied_cycle"] is None
    assert c["damping_ratio"] == pytest.approx(math.sin(delta) / 2, rel=1e-4)
    assert c["tau_amplitude"] == pytest.approx(ta, rel=1e-4) and c["gamma_amplitude"] == pytest.approx(ga, rel=1e-4)
    assert c["ru_end"] == pytest.approx(0.1, rel=1e-12) and c["stress_ratio_amplitude"] == pytest.approx(ta / 2e5, rel=1e-4)


def test_volume_held_strain_path_followed_equilibrium(gem_dense):
    c, s = gem_dense["curve"], gem_dense["summary"]
    assert s["completed"] and s["steps_done"] == 80 and s["cycles_done"] == 2
    assert np.max(np.abs(c["ev"])) < 1e-12
    assert np.all(c["gxy"] == 0.0) and np.all(c["residual"] <= TOL)
    np.testing.assert_allclose(c["eyy"], curves.cyclic_path(1e-3, 2, 40), rtol=0, atol=1e-15)
    rows = open(gem_dense["files"]["cycles_csv"]).read().splitlines()
    assert rows[0].split(",") == list(elementtests.CYCLE_COLUMNS) and len(rows) == 3


def test_elastic_range_matches_the_exact_tangent(dense):
    """At 1e-6 every contact sticks: the loop closes on a line of slope the tangent's G, with no
    area (damping) and no pore pressure."""
    s = elementtests.cyclic(dense, amplitude=1e-6, cycles=2, steps_per_cycle=8)["summary"]
    for c in s["cycles"]:
        assert c["shear_modulus"] == pytest.approx(s["shear_modulus_tangent"], rel=1e-6)
        assert abs(c["damping_ratio"]) < 1e-6
        assert abs(c["ru_end"]) < 1e-8


def test_modulus_falls_and_damping_rises_with_the_amplitude(dense, gem_dense):
    """The first cycle's secant G over the tangent's (G/G_max) and damping ratio at amplitudes
    2e-4 ... 4e-3: the degradation curves of soil dynamics, from grain contacts alone."""
    first = {a: elementtests.cyclic(dense, amplitude=a, cycles=1, steps_per_cycle=40)["summary"]["cycles"][0]
             for a in (2e-4, 5e-4, 4e-3)}
    first[1e-3] = gem_dense["summary"]["cycles"][0]
    g0 = gem_dense["summary"]["shear_modulus_tangent"]
    ratio = [first[a]["shear_modulus"] / g0 for a in sorted(first)]
    damping = [first[a]["damping_ratio"] for a in sorted(first)]
    assert 1.0 > ratio[0] > ratio[1] > ratio[2] > ratio[3] and ratio[0] > 0.98 and ratio[3] < 0.7
    assert 0.0 < damping[0] < damping[1] < damping[2] < damping[3] and damping[3] > 0.05


def test_gem_against_yade_dem_on_the_same_packing(dense, gem_dense):
    d = dem.cyclic(dense, amplitude=1e-3, cycles=2, points_per_cycle=40, inertial_number=1e-4)
    dc, gc = d["curve"], gem_dense["curve"]
    assert np.max(np.abs(dc["ev"])) < 1e-6 and len(dc["p"]) == len(gc["p"])
    assert np.max(np.abs(dc["eyy"] - gc["eyy"])) < 2e-6    # rows at the same strains
    tau = [0.5 * (c["sxx"] - c["syy"]) for c in (gc, dc)]
    assert np.max(np.abs(tau[1] - tau[0])) < 0.02 * np.max(np.abs(tau[0]))
    for cg, cd in zip(gem_dense["summary"]["cycles"], d["summary"]["cycles"]):
        assert cd["shear_modulus"] == pytest.approx(cg["shear_modulus"], rel=0.01)
        assert cd["damping_ratio"] == pytest.approx(cg["damping_ratio"], rel=0.1)
        assert abs(cd["ru_end"] - cg["ru_end"]) < 0.002


def test_cyclic_simple_shear_gem_against_exact_tangent_and_dem(dense):
    """γxy cycled with the area held: exx = eyy (of second order), the elastic range's modulus is
    the exact tangent's C_xyxy (not the pure-shear modulus: the cell is anisotropic), and GEM
    and DEM agree on the loops at ±0.1 %."""
    elastic = elementtests.cyclic(dense, amplitude=1e-6, cycles=1, steps_per_cycle=8, shear="simple")
    s, c = elastic["summary"], elastic["curve"]
    assert s["shear_modulus_tangent"] == pytest.approx(elastic["gem"].copy().trial(np.zeros(3)).tangent[2, 2])
    assert s["cycles"][0]["shear_modulus"] == pytest.approx(s["shear_modulus_tangent"], rel=1e-6)
    assert abs(s["cycles"][0]["damping_ratio"]) < 1e-6
    g = elementtests.cyclic(dense, amplitude=1e-3, cycles=2, steps_per_cycle=40, shear="simple")
    gc = g["curve"]
    assert np.max(np.abs(gc["ev"])) < 1e-12 and np.array_equal(gc["exx"], gc["eyy"])
    assert gc["exx"][-1] == pytest.approx(80 * (1e-4) ** 2 / 8, rel=1e-6)  # Δγ²/8 a step holds the area
    np.testing.assert_allclose(gc["gxy"], curves.cyclic_path(1e-3, 2, 40, "simple"), rtol=0, atol=1e-15)
    d = dem.cyclic(dense, amplitude=1e-3, cycles=2, points_per_cycle=40, inertial_number=1e-4, shear="simple")
    assert np.max(np.abs(d["curve"]["ev"])) < 1e-6 and np.max(np.abs(d["curve"]["gxy"] - gc["gxy"])) < 2e-6
    assert np.max(np.abs(d["curve"]["sxy"] - gc["sxy"])) < 0.02 * np.max(np.abs(gc["sxy"]))
    for cg, cd in zip(g["summary"]["cycles"], d["summary"]["cycles"]):
        assert cd["shear_modulus"] == pytest.approx(cg["shear_modulus"], rel=0.01)
        assert cd["damping_ratio"] == pytest.approx(cg["damping_ratio"], rel=0.1)
    assert g["summary"]["cycles"][0]["damping_ratio"] > 0.001
    with pytest.raises(InputError, match="shear must be one of"):
        elementtests.cyclic(dense, shear="torsion")
    with pytest.raises(InputError, match="shear must be one of"):
        dem.cyclic(dense, shear="torsion")


def test_loose_cell_builds_pore_pressure_to_the_stop(loose50, tmp_path):
    """At ±0.4 % the loose cell contracts cycle after cycle in both solvers; with the stop at
    p <= 50 % of p0 both tests end early, there, and without the stop GEM goes on."""
    kw = dict(amplitude=4e-3, cycles=10, liquefied_ratio=0.5)
    g = elementtests.cyclic(loose50, steps_per_cycle=40, out=str(tmp_path), **kw)["summary"]
    d = dem.cyclic(loose50, points_per_cycle=40, inertial_number=1e-4, **kw)["summary"]
    for s in (g, d):
        assert s["stopped_at_liquefaction"] and s["liquefied_cycle"] is not None and s["liquefied_cycle"] < 10
        assert s["final_p"] <= 0.5 * s["initial_p"] and s["max_ru"] >= 0.5
        ru = [c["ru_end"] for c in s["cycles"]]
        assert ru[0] > 0.05 and all(b > a - 0.02 for a, b in zip(ru, ru[1:]))
    assert g["completed"] and g["steps_done"] < 400
    on = elementtests.cyclic(loose50, steps_per_cycle=40, stop_at_liquefaction=False, **dict(kw, cycles=7))["summary"]
    assert on["steps_done"] == 280 and not on["stopped_at_liquefaction"]


def test_resume_is_bitwise_and_refuses_another_run(loose50, tmp_path):
    full, part = str(tmp_path / "full"), str(tmp_path / "part")
    kw = dict(amplitude=2e-3, cycles=2, steps_per_cycle=16)
    elementtests.cyclic(loose50, out=full, **kw)

    with pytest.raises(StopTest):
        elementtests.cyclic(loose50, out=part, progress=stop_after(19), **kw)
    res = elementtests.cyclic(loose50, out=part, resume=True, **kw)
    assert res["summary"]["resumed"] and res["summary"]["steps_done"] == 32
    rows = [csv_without_wall_time(f"{d}/gem_cyclic.csv") for d in (full, part)]
    assert len(rows[0]) == 34 and rows[0] == rows[1]
    assert open(f"{full}/gem_cyclic_cycles.csv").read() == open(f"{part}/gem_cyclic_cycles.csv").read()
    with pytest.raises(InputError, match="another run"):
        elementtests.cyclic(loose50, out=part, resume=True, **dict(kw, amplitude=1e-3))


@pytest.mark.parametrize("kwargs, message", [
    ({"amplitude": 0.0}, "amplitude"), ({"amplitude": 0.1}, "amplitude"), ({"cycles": 0}, "cycles"),
    ({"steps_per_cycle": 10}, "multiple of 4"), ({"pressure": -1.0}, "pressure"),
    ({"liquefied_ratio": 1.5}, "liquefied_ratio"),
])
def test_bad_inputs(dense, kwargs, message):
    args = dict(amplitude=1e-3, cycles=1, steps_per_cycle=8)
    args.update(kwargs)
    with pytest.raises(InputError, match=message):
        elementtests.cyclic(dense, **args)
    if "steps_per_cycle" not in kwargs:
        args.pop("steps_per_cycle")
        with pytest.raises(InputError, match=message):
            dem.cyclic(dense, points_per_cycle=8, **args)


def test_cli_cell_and_dem_cyclic(dense, tmp_path):
    path = str(tmp_path / "cell.npz")
    dense.save(path)
    out = {}
    for tool, extra in (("cell", ["--steps-per-cycle", "16", "--quiet", "--shear", "simple"]),
                        ("dem", ["--points-per-cycle", "16", "--inertial-number", "4e-4", "--shear", "simple"])):
        p = subprocess.run([sys.executable, "-m", "yade_fe2", tool, "cyclic", "--cell", path, "--amplitude", "5e-4",
                            "--cycles", "2", "--pressure", "2e5", "--out", str(tmp_path / tool), "--json", *extra],
                           capture_output=True, text=True, timeout=300)
        assert p.returncode == 0, p.stderr
        out[tool] = json.loads(p.stdout.strip().splitlines()[-1])
        name = "gem" if tool == "cell" else "dem"
        assert (tmp_path / tool / f"{name}_cyclic.png").stat().st_size > 0
        assert len((tmp_path / tool / f"{name}_cyclic_cycles.csv").read_text().splitlines()) == 3
    for s in out.values():
        assert s["initial_p"] == pytest.approx(2e5, rel=2e-3) and s["cycles_done"] == 2 and s["shear"] == "simple"
    assert out["dem"]["cycles"][1]["shear_modulus"] == pytest.approx(out["cell"]["cycles"][1]["shear_modulus"], rel=0.02)
    p = subprocess.run([sys.executable, "-m", "yade_fe2", "cell", "cyclic", "--cell", path, "--steps-per-cycle", "6",
                        "--out", str(tmp_path / "bad")], capture_output=True, text=True, timeout=120)
    assert p.returncode == 2 and "multiple of 4" in p.stderr


def test_cli_saves_the_cell_at_the_end_and_its_yade_scene(dense, tmp_path, capsys):
    """``--save-cell`` and ``--yade-scene`` of any cell test: the cell at the end of the test, in
    equilibrium at the curve's last stress, its provenance naming the test; the YADE scene has
    the same grains. A folder that does not exist is refused before the test runs."""
    from yade_fe2.cell import Cell
    from yade_fe2.cli import main
    from yade_fe2.structure import love_stress
    from yade_fe2.yadeio import import_scene

    path = str(tmp_path / "cell.npz")
    dense.save(path)
    saved, scene = str(tmp_path / "end.npz"), str(tmp_path / "end.yade.gz")
    code = main(["cell", "cyclic", "--cell", path, "--amplitude", "1e-3", "--cycles", "1", "--steps-per-cycle", "8",
                 "--out", str(tmp_path / "c"), "--save-cell", saved, "--yade-scene", scene, "--json", "--quiet"])
    assert code == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    end = Cell.load(saved)
    last = curves.read_curve(str(tmp_path / "c" / "gem_cyclic.csv"))
    np.testing.assert_allclose(love_stress(end), [last[k][-1] for k in ("sxx", "syy", "sxy")], rtol=1e-9, atol=1e-6)
    assert end.provenance["cyclic"]["amplitude"] == 1e-3 and end.provenance["cyclic"]["steps_done"] == 8
    assert summary["saved_cell"] == saved and summary["yade_scene"] == scene
    back = import_scene(scene, material=end.material)
    assert back.n_grains == end.n_grains
    np.testing.assert_allclose(np.sort(back.radii), np.sort(end.radii), rtol=1e-12)
    assert main(["cell", "cyclic", "--cell", path, "--save-cell", str(tmp_path / "no" / "x.npz"),
                 "--out", str(tmp_path / "d")]) == 2
    assert not (tmp_path / "d").exists()

"""The YADE batch scripts of scripts/, run by ``yade-batch`` as the README says, on small tables."""
import glob
import json
import os
import shutil
import subprocess

import numpy as np
import pytest

from yade_fe2.cell import Cell
from yade_fe2.structure import love_stress

SCRIPTS = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "scripts")

pytestmark = pytest.mark.skipif(shutil.which("yade-batch") is None,
                                reason="yade-batch is not installed (apt-get install yade)")


def yade_batch(tmp_path, table, script):
    """Runs ``yade-batch --job-threads=1 TABLE scripts/SCRIPT`` in ``tmp_path``; fails on a failed job."""
    path = tmp_path / "jobs.table"
    path.write_text(table)
    env = dict(os.environ, OMP_NUM_THREADS="1")
    proc = subprocess.run(["yade-batch", "--job-threads=1", "--log", str(tmp_path / "@.log"), str(path),
                           os.path.join(SCRIPTS, script)], cwd=tmp_path, env=env, capture_output=True,
                          text=True, timeout=600)
    logs = "".join(p.read_text() for p in sorted(tmp_path.glob("*.log")))
    # yade-batch exits 0 even when jobs fail: each job's log ends with its status
    assert proc.returncode == 0 and "(FAILED)" not in logs, proc.stdout[-3000:] + proc.stderr[-3000:] + logs[-3000:]


def test_pack_cells_batch_writes_a_cell_a_scene_and_its_structure(tmp_path):
    out = tmp_path / "cells"  # table values are Python expressions: strings are quoted
    yade_batch(tmp_path, f"description n seed out_dir\nn30s1 30 1 '{out}'\nn30s2 30 2 '{out}'\n",
               "pack_cells.py")
    cells = sorted(glob.glob(str(out / "*.npz")))
    assert len(cells) == 2
    for path in cells:
        cell = Cell.load(path)
        info = json.load(open(path[:-4] + ".json"))
        assert cell.n_grains == 30 and os.path.getsize(path[:-4] + ".yade.gz") > 0
        assert 0.05 < info["void_ratio"] < 0.5 and info["coordination"] > 3.0
        # isotropic at the table's default 0.2 MPa (compression negative)
        np.testing.assert_allclose(love_stress(cell)[:2], -0.2e6, rtol=0.05)
    a, b = (Cell.load(p) for p in cells)
    assert not np.allclose(a.radii, b.radii)  # two seeds, two packings


def fe2_batch(tmp_path, rows, script):
    """Runs an FE² batch script on a table of jobs of 2 steps each (``rows``: description -> the
    other columns' values) and checks every job's outputs; returns each job's summary."""
    out = tmp_path / "runs"
    columns = next(iter(rows.values())).keys()
    table = "description " + " ".join(columns) + " outDir\n" + "".join(
        f"{name} " + " ".join(values.values()) + f" '{out}'\n" for name, values in rows.items())
    yade_batch(tmp_path, table, script)
    summaries = {}
    for name in rows:
        found = glob.glob(str(out / name / "summary.*.json"))
        assert len(found) == 1, f"no summary for job {name}"
        summary = json.load(open(found[0]))
        lines = open(out / name / "curve.csv").read().splitlines()
        assert len(lines) == 1 + 3 and summary["steps"] == 2  # header, the initial state, 2 steps
        assert os.path.exists(out / name / "mesh.pvd") and os.path.exists(out / name / "curve.png")
        summaries[name] = summary
    return summaries


def test_fe2_biaxial_batch_runs_one_job_a_line(tmp_path):
    jobs = fe2_batch(tmp_path, {
        "s1": {"sigma3": "1e5", "law": "'toy'", "mesh": "'1x2'", "steps": "2", "axialStrain": "0.01", "growAfter": "0"},
        "s2": {"sigma3": "2e5", "law": "'toy'", "mesh": "'1x2'", "steps": "2", "axialStrain": "0.01", "growAfter": "2"},
    }, "fe2_biaxial.py")
    assert 0 < jobs["s1"]["peak_deviator"] < jobs["s2"]["peak_deviator"]  # the toy law's strength grows with σ3


def test_fe2_footing_batch_runs_one_job_a_line(tmp_path):
    jobs = fe2_batch(tmp_path, {
        "p1": {"surcharge": "1e5", "law": "'toy'", "mesh": "'3x2'", "steps": "2", "settlement": "0.02"},
        "p2": {"surcharge": "2e5", "law": "'toy'", "mesh": "'3x2'", "steps": "2", "settlement": "0.02"},
    }, "fe2_footing.py")
    # the surcharge's pressure plus the toy law's response, which grows with the pressure
    assert 1e5 < jobs["p1"]["peak_footing_pressure"] < jobs["p2"]["peak_footing_pressure"]


def test_cell_tests_batch_gem_and_dem_drained_undrained_and_cyclic(tmp_path):
    out = tmp_path / "tests"
    head = ("description test shear grains steps axialStrain amplitude cycles stepsPerCycle dem inertialNumber "
            "stressRatio outDir\n")
    yade_batch(tmp_path, head + "".join(f"{n} '{t}' '{sh}' 30 4 0.004 5e-4 2 8 True 1e-3 0.2 '{out}'\n"
                                        for n, t, sh in (("d", "biaxial", "axial"), ("u", "undrained", "axial"),
                                                         ("c", "cyclic", "simple"), ("s", "cyclic_stress", "axial"))),
               "cell_tests.py")
    (found,) = glob.glob(str(out / "s" / "summary.*.json"))
    s = json.load(open(found))["gem"]
    assert s["completed"] and s["cycles_done"] == 2 and s["stress_ratio"] == 0.2 and s["max_stress_error"] <= 1e-6
    d = json.load(open(found))["dem"]
    assert d["cycles_done"] == 2 and d["stress_ratio"] == 0.2
    assert d["cycles"][1]["gamma_amplitude"] == pytest.approx(s["cycles"][1]["gamma_amplitude"], rel=0.1)  # I = 1e-3
    for name in ("gem_cyclic_stress_cycles.csv", "dem_cyclic_stress_cycles.csv", "dem_cyclic_stress.png"):
        assert (out / "s" / name).stat().st_size > 0
    jobs = {}
    for name, test in (("d", "biaxial"), ("u", "undrained"), ("c", "cyclic")):
        (found,) = glob.glob(str(out / name / "summary.*.json"))
        jobs[name] = json.load(open(found))
        for f in ("cell.npz", "cell.yade.gz", f"gem_{test}.csv", f"gem_{test}.png", f"dem_{test}.csv", f"dem_{test}.png"):
            assert (out / name / f).stat().st_size > 0, f
        assert Cell.load(str(out / name / "cell.npz")).n_grains == 30
    d, u, c = jobs["d"], jobs["u"], jobs["c"]
    assert d["gem"]["completed"] and u["gem"]["completed"] and c["gem"]["completed"]
    assert d["gem"]["max_lateral_error"] < 1e-6 and u["gem"]["max_ev"] < 1e-12 and c["gem"]["max_ev"] < 1e-12
    # the same packing (seed 1), the same initial stiffness by GEM and DEM within a few percent
    assert d["dem"]["young"] == pytest.approx(d["gem"]["young"], rel=0.1)
    assert u["dem"]["shear_modulus"] == pytest.approx(u["gem"]["shear_modulus"], rel=0.1)
    assert c["gem"]["cycles_done"] == c["dem"]["cycles_done"] == 2 and c["gem"]["shear"] == c["dem"]["shear"] == "simple"
    assert c["dem"]["cycles"][1]["shear_modulus"] == pytest.approx(c["gem"]["cycles"][1]["shear_modulus"], rel=0.05)
    for name in ("gem_cyclic_cycles.csv", "dem_cyclic_cycles.csv"):
        assert len((out / "c" / name).read_text().splitlines()) == 3


def test_a_script_without_a_table_runs_as_default(tmp_path):
    """``yade -n -x script.py`` (the scripts' single-run mode) has no table, so YADE sets no
    ``description`` tag: job_tags names the run "default" (the FE² scripts failed there with a
    KeyError before)."""
    script = tmp_path / "job.py"
    script.write_text("import json\nfrom yade import utils\nutils.readParamsFromTable(a=1, noTableOk=True)\n"
                      "from yade_fe2.yadeenv import job_tags\nprint('TAGS', json.dumps(job_tags()))\n")
    proc = subprocess.run(["yade", "-n", "-x", str(script)], cwd=tmp_path, capture_output=True, text=True,
                          timeout=120, env=dict(os.environ, OMP_NUM_THREADS="1"))
    line = next(l for l in proc.stdout.splitlines() if l.startswith("TAGS "))
    tags = json.loads(line[5:])
    assert tags["description"] == "default" and tags["d.id"] and tags["params"] == ""

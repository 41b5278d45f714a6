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


def test_fe2_biaxial_batch_runs_one_job_a_line(tmp_path):
    out = tmp_path / "runs"
    table = ("description sigma3 law mesh steps axialStrain growAfter outDir\n"
             f"s1 1e5 'toy' '1x2' 2 0.01 0 '{out}'\n"
             f"s2 2e5 'toy' '1x2' 2 0.01 2 '{out}'\n")
    yade_batch(tmp_path, table, "fe2_biaxial.py")
    peaks = {}
    for name in ("s1", "s2"):
        summaries = glob.glob(str(out / name / "summary.*.json"))
        assert len(summaries) == 1, f"no summary for job {name}"
        summary = json.load(open(summaries[0]))
        rows = open(out / name / "curve.csv").read().splitlines()
        assert len(rows) == 1 + 3 and summary["steps"] == 2  # header, the initial state, 2 steps
        assert os.path.exists(out / name / "mesh.pvd") and os.path.exists(out / name / "curve.png")
        peaks[name] = summary["peak_deviator"]
    assert 0 < peaks["s1"] < peaks["s2"]  # pressure dependence of the toy law's strength


def test_fe2_footing_batch_runs_one_job_a_line(tmp_path):
    out = tmp_path / "runs"
    table = ("description surcharge law mesh steps settlement outDir\n"
             f"p1 1e5 'toy' '3x2' 2 0.02 '{out}'\n"
             f"p2 2e5 'toy' '3x2' 2 0.02 '{out}'\n")
    yade_batch(tmp_path, table, "fe2_footing.py")
    pressure = {}
    for name in ("p1", "p2"):
        summaries = glob.glob(str(out / name / "summary.*.json"))
        assert len(summaries) == 1, f"no summary for job {name}"
        summary = json.load(open(summaries[0]))
        rows = open(out / name / "curve.csv").read().splitlines()
        assert len(rows) == 1 + 3 and summary["steps"] == 2  # header, the initial state, 2 steps
        assert os.path.exists(out / name / "mesh.pvd") and os.path.exists(out / name / "curve.png")
        pressure[name] = summary["peak_footing_pressure"]
    assert 1e5 < pressure["p1"] < pressure["p2"]  # the surcharge's pressure plus the toy law's response

"""YADE dynamic DEM biaxial reference test: the servo holds the lateral stress, the cell hardens."""
import json
import os
import subprocess

import numpy as np
import pytest

from yade_fe2 import curves, dem
from yade_fe2.errors import InputError
from yade_fe2.packing import pack_cell


@pytest.fixture(scope="module")
def cell40():
    return pack_cell(40, seed=1)


@pytest.fixture(scope="module")
def run40(cell40, tmp_path_factory):
    out = str(tmp_path_factory.mktemp("dem") / "curve.csv")
    return dem.biaxial(cell40, axial_strain=0.01, n_records=30, out=out)


def test_lateral_stress_held(run40, cell40):
    c, s = run40["curve"], run40["summary"]
    s3 = s["lateral_stress"]  # default: the cell's own -σxx
    assert s3 == pytest.approx(-cell40.provenance["stress"][0], rel=1e-9)
    assert np.max(np.abs(c["sxx"] + s3)) / s3 < 5e-3  # σxx held at -σ3 throughout
    assert np.max(np.abs(c["sxy"])) / s3 < 5e-3  # σxy held at 0


def test_hardening_and_kinematics(run40):
    c, s = run40["curve"], run40["summary"]
    assert c["stress_ratio"][0] == pytest.approx(1.0, abs=0.01)
    assert c["stress_ratio"].max() > 1.5  # σ1/σ3 rises well above 1 within 1 % axial strain
    assert np.all(np.diff(c["stress_ratio"][:10]) > 0)  # monotonic start
    assert -c["eyy"][-1] == pytest.approx(0.01, rel=1e-3)
    assert np.all(np.diff(-c["eyy"]) > 0)
    assert c["exx"][-1] > 0  # lateral expansion under axial compression
    assert s["young"] > 0 and 0 < s["poisson"] < 0.5
    assert c["iterations"].sum() == s["dem_steps"]
    assert s["inertial_number"] == pytest.approx(1e-4)
    # dense records at small strain: the modulus fit window holds several rows
    assert np.count_nonzero(-c["eyy"] <= 2.5e-4) >= 5


def test_csv_has_declared_columns(run40):
    path = run40["path"]
    with open(path) as f:
        header = f.readline().strip().split(",")
    assert tuple(header) == curves.NAMES
    back = curves.read_curve(path)
    assert len(back["step"]) == 30
    np.testing.assert_allclose(back["syy"], run40["curve"]["syy"], rtol=1e-15)


def test_consolidates_to_other_lateral_stress(cell40):
    res = dem.biaxial(cell40, axial_strain=0.002, lateral_stress=0.25e6, n_records=10)
    c = res["curve"]
    assert c["sxx"][0] == pytest.approx(-0.25e6, rel=5e-3)
    assert c["syy"][0] == pytest.approx(-0.25e6, rel=5e-3)
    assert res["summary"]["consolidation_steps"] > 0
    assert np.max(np.abs(c["sxx"] + 0.25e6)) / 0.25e6 < 5e-3


def test_record_strains():
    e = dem.record_strains(0.1, 100)
    assert len(e) == 100 and e[0] == 0 and e[-1] == pytest.approx(0.1)
    assert np.all(np.diff(e) > 0) and np.count_nonzero(e <= 2.5e-4) >= 5


@pytest.mark.parametrize("kwargs, message", [
    (dict(axial_strain=0.0), "axial_strain"), (dict(axial_strain=0.9), "axial_strain"),
    (dict(lateral_stress=-1e5), "lateral_stress"), (dict(strain_rate=0.0), "strain_rate"),
    (dict(inertial_number=1.0), "inertial_number"), (dict(damping=1.5), "damping"),
    (dict(n_records=3), "n_records"),
])
def test_bad_inputs(cell40, kwargs, message):
    with pytest.raises(InputError, match=message):
        dem.biaxial(cell40, **kwargs)


def test_cli_dem_biaxial(cell40, tmp_path):
    cell40.save(str(tmp_path / "c.npz"))
    env = dict(os.environ, OMP_NUM_THREADS="1")
    out = subprocess.run(
        ["/usr/bin/python3", "-m", "yade_fe2", "dem", "biaxial", "--cell", "c.npz", "--axial-strain", "0.003",
         "--records", "12", "--out", "d", "--json"],
        capture_output=True, text=True, timeout=120, env=env, cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    summary = json.loads(out.stdout.strip().splitlines()[-1])
    for key in ("young", "poisson", "peak_stress_ratio", "peak_friction_deg", "wall_time", "dem_steps",
                "inertial_number"):
        assert key in summary
    for name in ("dem_biaxial.csv", "dem_biaxial.png", "dem_biaxial.json"):
        assert (tmp_path / "d" / name).is_file()

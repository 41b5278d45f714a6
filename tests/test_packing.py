"""Packing of periodic cells with YADE: determinism, the state at p0, input checks, the CLI."""
import json
import os
import subprocess

import numpy as np
import pytest

from yade_fe2 import packing, structure, yadeio
from yade_fe2.cell import Cell, Material
from yade_fe2.errors import InputError


def _same(a, b):
    return (all(np.array_equal(getattr(a, k), getattr(b, k)) for k in ("hsize", "centres", "radii", "rotations"))
            and all(np.array_equal(getattr(a.contacts, k), getattr(b.contacts, k))
                    for k in ("i", "j", "shift", "fn", "ft", "bonded")))


def test_same_seed_same_cell(packed30):
    again = packing.pack_cell(30, seed=7)
    assert _same(packed30, again)  # bitwise
    other = packing.pack_cell(30, seed=8)
    assert not np.array_equal(other.radii, packed30.radii)


def test_packed_state(packed30):
    cell = packed30
    idx = structure.indices(cell)
    p0 = 0.2e6
    tol = cell.provenance["parameters"]["stress_tol"]
    assert idx["sxx"] == pytest.approx(-p0, rel=2 * tol)
    assert idx["syy"] == pytest.approx(-p0, rel=2 * tol)
    assert abs(idx["sxy"]) < 2 * tol * p0
    assert cell.provenance["unbalanced_force"] < 1e-3
    assert 0.1 < idx["void_ratio"] < 0.3  # the paper: about 0.17
    assert 3.5 < idx["coordination"] < 5.0  # the paper: about 4.2
    assert np.all(cell.contacts.fn <= 0) and np.all(cell.contacts.ft == 0)  # frictionless packing
    assert cell.material == Material()  # friction given after packing
    frac = np.linalg.solve(cell.hsize, cell.centres.T)
    assert np.all((frac >= 0) & (frac < 1))  # centres wrapped into the (slightly sheared) cell
    prov = cell.provenance
    assert prov["parameters"]["seed"] == 7 and prov["parameters"]["n"] == 30
    assert prov["yade_version"] == yadeio.yade_version() and prov["dem_steps"] > 0
    assert np.all((2 * cell.radii >= 0.3e-3) & (2 * cell.radii <= 0.6e-3))


def test_saved_cell_reloads(packed30, tmp_path):
    path = str(tmp_path / "c.npz")
    packed30.save(path)
    assert _same(Cell.load(path), packed30)


def test_wrap_keeps_branch_vectors(packed30):
    cell = packed30.copy()
    before = cell.branch_vectors()
    cell.centres += np.array([2.0, -3.0]) @ cell.hsize.T  # move everything out by whole periods
    packing.wrap_into_cell(cell)
    np.testing.assert_allclose(cell.branch_vectors(), before, atol=1e-15)
    np.testing.assert_allclose(cell.centres, packed30.centres, atol=1e-15)


@pytest.mark.parametrize("kwargs, message", [
    (dict(n=9), "too few"),
    (dict(n=30.5), "integer"),
    (dict(dmin=0.6e-3, dmax=0.3e-3), "empty"),
    (dict(dmin=-1e-3), "dmin"),
    (dict(dmax=0.0), "dmax"),
    (dict(p0=0.0), "p0"),
    (dict(p0=-1e5), "p0"),
    (dict(packing_friction_deg=90.0), "packing friction"),
    (dict(inertial_number=0.5), "quasi-static"),
    (dict(damping=1.0), "damping"),
])
def test_bad_inputs(monkeypatch, kwargs, message):
    monkeypatch.setattr(yadeio, "_yade", lambda: pytest.fail("YADE touched before validation"))
    args = dict(n=30, seed=1)
    args.update(kwargs)
    with pytest.raises(InputError, match=message):
        packing.pack_cell(**args)


@pytest.mark.parametrize("kwargs, message", [
    (dict(kn=-1.0), "kn"), (dict(kn=0.0), "kn"), (dict(kt=-5.0), "kt"),
    (dict(friction_deg=90.0), "friction"), (dict(friction_deg=-1.0), "friction"),
    (dict(cohesion=-0.1), "cohesion"),
])
def test_bad_material(kwargs, message):
    with pytest.raises(InputError, match=message):
        Material(**kwargs)


def test_bad_material_object(monkeypatch):
    monkeypatch.setattr(yadeio, "_yade", lambda: pytest.fail("YADE touched before validation"))
    mat = Material()
    mat.kt = -1.0  # dataclasses do not re-validate on assignment; pack_cell does
    with pytest.raises(InputError, match="kt"):
        packing.pack_cell(30, material=mat)
    with pytest.raises(InputError, match="Material"):
        packing.pack_cell(30, material={"kn": 1})


def test_too_small_for_collider(monkeypatch):
    monkeypatch.setattr(yadeio, "_yade", lambda: pytest.fail("YADE touched before validation"))
    with pytest.raises(InputError, match="more grains"):
        packing.pack_cell(10, dmin=0.1e-3, dmax=0.6e-3, seed=3)


def _overlap_free(cell):
    d = cell.centres[:, None, :] - cell.centres[None, :, :]
    d -= cell.hsize[0, 0] * np.round(d / cell.hsize[0, 0])
    gap = np.sqrt((d**2).sum(-1)) - (cell.radii[:, None] + cell.radii[None, :])
    np.fill_diagonal(gap, np.inf)
    return gap.min() > 0


def test_loose_start_places_largest_first_where_the_drawn_order_jams():
    """Seed 20 leaves a late large disk of 50 no room in the drawn order (as do 9 of the 128
    cells of a heterogeneous 4 x 8 run of 50-grain cells); the fallback places the same radii
    largest first, overlap-free, while a seed that places in the drawn order keeps it."""
    import math

    for seed, jams in ((20, True), (1, False)):
        rng = np.random.default_rng(seed)
        radii = 0.5 * rng.uniform(0.3e-3, 0.6e-3, 50)
        side = math.sqrt(math.pi * float(np.sum(radii**2)) / 0.45)
        drawn = packing._place(radii, side, rng)
        assert (drawn is None) == jams
        cell = packing.initial_cell(50, 0.3e-3, 0.6e-3, seed, Material())
        np.testing.assert_array_equal(cell.radii, radii)
        assert _overlap_free(cell)
        if not jams:
            np.testing.assert_array_equal(cell.centres, drawn)
    with pytest.raises(InputError, match="lower phi0"):
        packing.initial_cell(50, 0.3e-3, 0.6e-3, 20, Material(), phi0=0.7)


def test_cohesion_bonds_packed_contacts():
    cell = packing.pack_cell(20, seed=2, material=Material(cohesion=0.1))
    assert cell.contacts.bonded.all() and cell.material.cohesion == 0.1


def _cli(*args, cwd):
    env = dict(os.environ, OMP_NUM_THREADS="1")
    return subprocess.run(["/usr/bin/python3", "-m", "yade_fe2", "pack", *args], capture_output=True,
                          text=True, timeout=120, env=env, cwd=cwd)


def test_cli_pack_json(packed30, tmp_path):
    out = _cli("--n", "30", "--seed", "7", "--json", "--out", "c.npz", "--yade-scene", "c.yade.gz", cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    summary = json.loads(out.stdout.strip().splitlines()[-1])
    for key in ("void_ratio", "coordination", "coordination_no_rattlers", "fabric_ratio", "p", "N",
                "wall_time", "dem_steps"):
        assert key in summary
    assert summary["N"] == 30 and summary["p"] == pytest.approx(0.2e6, rel=2e-3)
    cell = Cell.load(str(tmp_path / "c.npz"))
    assert _same(cell, packed30)  # another process, the same cell
    assert (tmp_path / "c.yade.gz").is_file()


def test_cli_pack_bad_input(tmp_path):
    out = _cli("--n", "5", "--json", cwd=tmp_path)
    assert out.returncode == 2
    assert "yade-fe2: error:" in out.stderr and "at least 10" in out.stderr

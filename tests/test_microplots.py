"""Micro figures: grain, rotation and fluctuation increments between two states of a cell."""
import os

import numpy as np
import pytest

from yade_fe2 import cli
from yade_fe2.errors import InputError
from yade_fe2.microplots import grain_motion, held_grains, plot_micro


def deformed(cell, strain, fluct=None, rot=None):
    """``cell`` under the affine strain ``strain`` (Voigt) plus grain displacements ``fluct``."""
    b = cell.copy()
    exx, eyy, gxy = strain
    F = np.eye(2) + np.array([[exx, gxy / 2], [gxy / 2, eyy]])
    b.hsize = F @ cell.hsize
    b.centres = cell.centres @ F.T + (0 if fluct is None else fluct)
    b.rotations = cell.rotations + (0 if rot is None else rot)
    b.strain = np.asarray(cell.strain) + np.asarray(strain)
    return b


def test_affine_motion_has_no_fluctuation_and_periodic_jumps_are_removed(lattice):
    a = lattice("hex", 4, 4, 1e-3)
    fl = np.zeros((16, 2))
    fl[5] = [2e-6, -1e-6]
    rot = np.linspace(-1e-3, 1e-3, 16)
    b = deformed(a, [1e-3, -2e-3, 5e-4], fl, rot)
    b.centres[3] += b.hsize[:, 0]          # grain 3 wrapped into the neighbouring image
    d, r, f = grain_motion(a, b)
    np.testing.assert_allclose(f, fl, atol=1e-15)
    np.testing.assert_allclose(r, rot)
    np.testing.assert_allclose(d[3], a.centres[3] @ np.array([[1e-3, 2.5e-4], [2.5e-4, -2e-3]]).T, atol=1e-15)


def test_held_grains_and_figure(lattice, tmp_path):
    a = lattice("hex", 4, 4, 1e-3)
    assert held_grains(a).all()            # six contacts each
    a.contacts.fn[a.contacts.i == 0] = 0.0
    a.contacts.fn[a.contacts.j == 0] = 0.0
    assert not held_grains(a)[0] and held_grains(a)[1:].all()
    b = deformed(a, [0.0, -1e-3, 0.0])
    png = str(tmp_path / "micro.png")
    figs = plot_micro(a, b, png, steps=2)
    assert os.path.getsize(png) > 10_000
    assert figs["mean_fluctuation"] == pytest.approx(0.0, abs=1e-15)
    assert figs["mean_velocity"] > 0


def test_cli_and_bad_input(lattice, tmp_path):
    a, c = lattice("hex", 4, 4, 1e-3), lattice("hex", 2, 2, 1e-3)
    pa, pb, pc = (str(tmp_path / n) for n in ("a.npz", "b.npz", "c.npz"))
    a.save(pa), deformed(a, [0.0, -1e-3, 0.0]).save(pb), c.save(pc)
    assert cli.main(["cell", "micro", pa, pb, "--out", str(tmp_path / "m.png")]) == 0
    with pytest.raises(InputError, match="different grains"):
        grain_motion(a, c)
    assert cli.main(["cell", "micro", pa, pc, "--out", str(tmp_path / "x.png")]) == 2

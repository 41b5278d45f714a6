"""The shear-band tools of validation/specimen_dem_study.py (no YADE): the grid strain fit of
grain displacements is exact for an affine field, and the Radon band angle finds a synthetic
band's inclination (and does not take a barrel-shaped, row-wise field for a band)."""
import math
import os
import sys

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "validation"))

import specimen_dem_study as S  # noqa: E402


def test_strain_field_of_an_affine_displacement():
    rng = np.random.default_rng(0)
    ref = rng.uniform(0, 0.02, (1500, 2)) * [1, 2]
    G = np.array([[0.01, 0.004], [-0.002, -0.03]])
    cur = ref + ref @ G.T + [1e-4, -2e-4]
    X, Y, g, ev = S.strain_field(ref, cur, 0.002, 0.0025, (0, 0.02, 0, 0.04))
    ok = np.isfinite(g)
    assert ok.mean() > 0.9
    assert np.allclose(g[ok], math.hypot(G[0, 0] - G[1, 1], G[0, 1] + G[1, 0]), rtol=1e-9)
    assert np.allclose(ev[ok], G[0, 0] + G[1, 1], rtol=1e-9)


def test_band_angle_of_a_synthetic_band():
    x, y = np.meshgrid(np.linspace(0, 0.02, 41), np.linspace(0, 0.04, 81))
    x, y = x.ravel(), y.ravel()
    for incl in (35, 58, 70):
        t = math.radians(incl)
        dist = -(x - 0.01) * math.sin(t) + (y - 0.02) * math.cos(t)  # distance to a rising line
        barrel = 0.02 * np.exp(-((y - 0.02) / 0.01) ** 2)            # row-wise, no band
        g = 0.01 + barrel + 0.05 * np.exp(-(dist / 0.0008) ** 2)
        got = S.band_angles(x, y, g, 0.0012)
        assert abs(got["rising"] - incl) <= 2, (incl, got["rising"])
    # a barrel alone is no rising band at a fixed angle: its best strip is no better than the rows
    got = S.band_angles(x, y, 0.01 + 0.02 * np.exp(-((y - 0.02) / 0.01) ** 2), 0.0012)
    assert got["rising_score"] < 0.2 * 0.02

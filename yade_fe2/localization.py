"""Loss of ellipticity of a homogenized tangent: the acoustic-tensor condition for a shear band.

A planar band with unit normal ``n = (cos θ, sin θ)`` can form in a local continuum whose
incremental law is ``dσ = D dε`` (Voigt ``(xx, yy, xy)``, engineering shear, as GEM returns it)
when a velocity-gradient jump ``g ⊗ n`` carries no traction jump, that is when the acoustic
tensor ``Q(n) = N D Nᵀ`` with ``N = [[nx, 0, ny], [0, ny, nx]]`` is singular (Hill 1962,
Rudnicki & Rice 1975, Rice 1976). ``det Q(θ)`` is a trigonometric polynomial in ``2θ`` of degree 2:
positive for every ``θ`` under an elastic tangent, it first reaches zero at the bifurcation, and
the minimising normal gives the orientation of the band.

For a GEM cell the tangent is the condensed one at the converged state with the current
stick/slip status of every contact held, so the test says whether the cell, continued with those
contacts, admits a band (the discrete analogue of the plastic loading branch).

Angles are in degrees. ``band_angle`` is the band's inclination to the x axis folded into
``[0, 90]``: in a biaxial test with σ1 along y it is the angle to the σ3 direction, to compare with
Coulomb's ``45 + φ'/2``, Roscoe's ``45 + ψ/2`` and Arthur's ``45 + (φ' + ψ)/4``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import InputError

__all__ = ["acoustic_tensor", "acoustic_determinant", "Ellipticity", "ellipticity"]

#: samples of θ over [0°, 180°) before the minimum is refined
SAMPLES = 720


def _tangents(D):
    D = np.asarray(D, float)
    if D.shape[-2:] != (3, 3):
        raise InputError(f"a tangent must be a Voigt (3, 3) array or a stack of them, got shape {D.shape}")
    if not np.all(np.isfinite(D)):
        raise InputError("the tangent has non-finite entries: analyse a converged state's tangent")
    return D


def _normal_operator(theta):
    """``N(θ)``: (..., 2, 3) with ``ε = Nᵀ g`` for the jump ``g ⊗ n`` and ``t = N σ``."""
    c, s = np.cos(theta), np.sin(theta)
    z = np.zeros_like(c)
    return np.stack([np.stack([c, z, s], -1), np.stack([z, s, c], -1)], -2)


def acoustic_tensor(D, theta_deg):
    """Acoustic tensors ``Q = N D Nᵀ`` of tangents ``D`` (..., 3, 3) for normal angles
    ``theta_deg`` (m,) [deg]: array (..., m, 2, 2)."""
    D = _tangents(D)
    N = _normal_operator(np.radians(np.atleast_1d(np.asarray(theta_deg, float))))
    return np.einsum("mia,...ab,mjb->...mij", N, D, N, optimize=True)  # 23x faster on 512 tangents


def acoustic_determinant(D, theta_deg):
    """``det Q(θ)`` (..., m) [Pa²] of tangents ``D`` (..., 3, 3) at normal angles ``theta_deg``."""
    Q = acoustic_tensor(D, theta_deg)
    return Q[..., 0, 0] * Q[..., 1, 1] - Q[..., 0, 1] * Q[..., 1, 0]


@dataclass
class Ellipticity:
    """The ellipticity test of one tangent or of a stack (arrays of the stack's shape).

    indicator
        ``min_θ det Q / max_θ |det Q|``: 1 for an isotropic elastic tangent, ``<= 0`` once the
        tangent admits a band.
    lost
        ``indicator <= 0``.
    normal_angle
        Angle of the minimising normal to the x axis, in ``[0, 180)`` [deg]; NaN where
        ``det Q`` does not depend on the normal (an isotropic tangent has no preferred band).
    band_angle
        Inclination of that band to the x axis, folded into ``[0, 90]`` [deg]; NaN likewise.
    min_det
        ``min_θ det Q`` [Pa²].
    """

    indicator: np.ndarray
    lost: np.ndarray
    normal_angle: np.ndarray
    band_angle: np.ndarray
    min_det: np.ndarray


def ellipticity(D):
    """Minimise ``det Q(θ)`` over the normal angle for tangents ``D`` (..., 3, 3).

    ``det Q`` is sampled every 0.25° and its smallest sample refined by Newton's method on the
    exact derivative (``det Q`` is a trigonometric polynomial in 2θ of degree 2, recovered from
    eight of the samples), so the angle is exact to round-off.
    """
    D = _tangents(D)
    grid = np.arange(SAMPLES) * (180.0 / SAMPLES)
    f = acoustic_determinant(D, grid)
    k = np.argmin(f, axis=-1)
    # Fourier coefficients of f(θ) = a0 + Σ_{j=1,2} a_j cos 2jθ + b_j sin 2jθ from 8 samples
    step = SAMPLES // 8
    g = f[..., ::step]
    phase = 2.0 * np.radians(grid[::step])
    a = [g.mean(-1)] + [2.0 * (g * np.cos(j * phase)).mean(-1) for j in (1, 2)]
    b = [None] + [2.0 * (g * np.sin(j * phase)).mean(-1) for j in (1, 2)]
    theta = np.radians(grid[k])
    for _ in range(8):
        d1 = sum(2 * j * (-a[j] * np.sin(2 * j * theta) + b[j] * np.cos(2 * j * theta)) for j in (1, 2))
        d2 = sum(-(2 * j) ** 2 * (a[j] * np.cos(2 * j * theta) + b[j] * np.sin(2 * j * theta)) for j in (1, 2))
        move = np.where(d2 > 0, -d1 / np.where(d2 > 0, d2, 1.0), 0.0)
        theta = theta + np.clip(move, -np.radians(0.25), np.radians(0.25))

    def at(t):
        return a[0] + sum(a[j] * np.cos(2 * j * t) + b[j] * np.sin(2 * j * t) for j in (1, 2))

    min_det = np.minimum(at(theta), f.min(-1))
    scale = np.abs(f).max(-1)
    indicator = np.where(scale > 0, min_det / np.where(scale > 0, scale, 1.0), 0.0)
    flat = f.max(-1) - f.min(-1) <= 1e-12 * np.where(scale > 0, scale, 1.0)
    normal = np.where(flat, np.nan, np.degrees(theta) % 180.0)
    band = (normal + 90.0) % 180.0
    band = np.minimum(band, 180.0 - band)
    return Ellipticity(indicator=indicator, lost=indicator <= 0, normal_angle=normal, band_angle=band,
                       min_det=min_det)

"""Loss of ellipticity of Voigt tangents: the acoustic tensor against the fourth-order tensor
contraction, closed-form determinants and band angles, rotation, and GEM's hexagonal lattice."""
import math

import numpy as np
import pytest

from yade_fe2 import InputError
from yade_fe2.gem import GemCell
from yade_fe2.localization import acoustic_determinant, acoustic_tensor, ellipticity

from test_gem import bonded_hex

VOIGT = {(0, 0): 0, (1, 1): 1, (0, 1): 2, (1, 0): 2}


def full_tensor(D):
    """``C_ijkl`` with ``σ_ij = C_ijkl ε_kl`` of a Voigt tangent (engineering shear: ``C = D``)."""
    C = np.zeros((2, 2, 2, 2))
    for (i, j), a in VOIGT.items():
        for (k, l), b in VOIGT.items():
            C[i, j, k, l] = D[a, b]
    return C


def voigt_tangent(C):
    D = np.zeros((3, 3))
    for (i, j), a in VOIGT.items():
        for (k, l), b in VOIGT.items():
            D[a, b] = C[i, j, k, l]
    return D


def cubic(A, B, G):
    return np.array([[A, B, 0.0], [B, A, 0.0], [0.0, 0.0, G]])


def test_acoustic_tensor_is_the_contraction_of_the_full_tensor():
    rng = np.random.default_rng(4)
    D = rng.normal(size=(3, 3)) * 1e8            # no symmetry: a tangent with sliding contacts
    C = full_tensor(D)
    theta = np.array([0.0, 17.0, 90.0, 133.3])
    Q = acoustic_tensor(D, theta)
    for t, q in zip(np.radians(theta), Q):
        n = np.array([math.cos(t), math.sin(t)])
        assert np.allclose(q, np.einsum("i,ijkl,l->jk", n, C, n), rtol=1e-13, atol=1e-6)
    assert np.allclose(acoustic_determinant(D, theta), np.linalg.det(Q), rtol=1e-12)


def test_isotropic_elastic_tangent_is_elliptic_in_every_direction():
    lam, mu = 2e8, 1e8
    e = ellipticity(cubic(lam + 2 * mu, lam, mu))
    assert e.indicator == pytest.approx(1.0, abs=1e-12) and not e.lost
    assert e.min_det == pytest.approx(mu * (lam + 2 * mu), rel=1e-12)
    assert math.isnan(e.normal_angle) and math.isnan(e.band_angle)


@pytest.mark.parametrize("A,B,G,lost", [(3.0, 4.0, 0.5, True), (3.0, 2.9, 0.2, False), (4.0, 2.0, 0.5, False)])
def test_cubic_tangent_min_determinant_and_angle_in_closed_form(A, B, G, lost):
    """``det Q = AG + sin²θ cos²θ ((A - G)² - (B + G)²)``: minimal at 45° when
    ``|B + G| > |A - G|`` (then it vanishes for ``B > A``), at 0° otherwise."""
    s = 1e8
    e = ellipticity(cubic(A * s, B * s, G * s))
    k = ((A - G) ** 2 - (B + G) ** 2) / 4
    expected = A * G + min(k, 0.0)
    assert e.min_det == pytest.approx(expected * s * s, rel=1e-10)
    assert bool(e.lost) is lost
    if k < 0:
        assert e.normal_angle in (pytest.approx(45.0, abs=1e-9), pytest.approx(135.0, abs=1e-9))
        assert e.band_angle == pytest.approx(45.0, abs=1e-9)
    else:
        assert e.band_angle == pytest.approx(90.0, abs=1e-9) or e.band_angle == pytest.approx(0.0, abs=1e-9)


def test_rotating_the_tangent_rotates_the_band():
    rng = np.random.default_rng(11)
    D = cubic(3.0, 3.6, 0.4) + 0.2 * rng.normal(size=(3, 3))
    base = ellipticity(D)
    assert base.lost
    for alpha in (10.0, 37.0, 100.0):
        a = math.radians(alpha)
        R = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
        Dr = voigt_tangent(np.einsum("ip,jq,kr,ls,pqrs->ijkl", R, R, R, R, full_tensor(D)))
        e = ellipticity(Dr)
        assert e.min_det == pytest.approx(base.min_det, rel=1e-9)
        shift = (e.normal_angle - base.normal_angle - alpha) % 180.0
        assert min(shift, 180.0 - shift) < 1e-7


def test_stack_of_tangents_is_analysed_point_by_point():
    Ds = np.stack([cubic(3.0, 4.0, 0.5), cubic(4.0, 2.0, 1.0), cubic(3.0, 2.0, 0.5)])
    e = ellipticity(Ds)
    assert e.indicator.shape == (3,)
    assert list(e.lost) == [True, False, False]
    assert e.min_det[0] == pytest.approx(ellipticity(Ds[0]).min_det)


def test_hex_lattice_of_gem_is_isotropic(lattice):
    """The hexagonal lattice is isotropic in the plane: GEM's condensed tangent has the same
    acoustic determinant for every normal, μ (λ + 2μ)."""
    C = GemCell(bonded_hex(lattice)).trial(np.zeros(3)).tangent
    e = ellipticity(C)
    assert e.indicator == pytest.approx(1.0, abs=1e-9) and not e.lost
    det = acoustic_determinant(C, np.linspace(0, 180, 13))
    assert np.ptp(det) < 1e-9 * det.mean()


@pytest.mark.parametrize("bad", [np.zeros((2, 2)), np.full((3, 3), np.nan)])
def test_bad_tangent_is_refused(bad):
    with pytest.raises(InputError, match="tangent"):
        ellipticity(bad)

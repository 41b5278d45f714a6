"""Point laws: the material of one macro Gauss point, behind a small protocol.

A *point law* is a picklable object with

``stress`` : (3,) array
    The committed stress (Voigt ``(xx, yy, xy)``, Pa, tension positive).
``trial(dstrain) -> (stress, tangent)``
    Stress (3,) and consistent tangent (3, 3) (``dσ = C dε``, engineering shear) after the
    strain increment ``dstrain`` (3,) measured from the last committed state; every call
    restarts from that state. Raises :class:`~yade_fe2.errors.ConvergenceError` if the point
    cannot reach equilibrium.
``commit()``
    Accept the last trial as the new committed state.
``fields() -> dict``
    Per-point scalars for output (e.g. ``void_ratio``, ``coordination``).
``keep()`` and ``restore()`` (optional)
    Keep the last trial apart from later trials, and make it the last trial again (so that
    ``commit()`` accepts it), for a law whose trial depends on the trials before it: the macro
    solver then goes back to its best iterate exactly instead of solving it again. A kept trial
    is not part of the pickled state.

The GEM cell law is :class:`yade_fe2.gem_law.GemLaw`; this module holds the laws the macro layer
is tested with: :class:`LinearElastic` (plane strain) and :class:`HyperbolicElastic`, a smooth
nonlinear elastic law with an exact tangent (so that Newton converges quadratically).
"""
from __future__ import annotations

import math
import time

import numpy as np

from ..errors import ConvergenceError, InputError

__all__ = ["LinearElastic", "HyperbolicElastic", "plane_strain_stiffness", "isotropic_stress"]


def isotropic_stress(pressure):
    """The Voigt stress ``-pressure * I`` (compression negative)."""
    return np.array([-float(pressure), -float(pressure), 0.0])


def plane_strain_stiffness(young, poisson):
    """Plane-strain isotropic stiffness (3, 3) in Voigt form with engineering shear strain."""
    if not (np.isfinite(young) and young > 0):
        raise InputError(f"Young's modulus must be a positive number, got {young!r}")
    if not (-1.0 < poisson < 0.5):
        raise InputError(f"Poisson's ratio must be in (-1, 0.5), got {poisson!r}")
    lam = young * poisson / ((1 + poisson) * (1 - 2 * poisson))
    mu = young / (2 * (1 + poisson))
    return np.array([[lam + 2 * mu, lam, 0.0], [lam, lam + 2 * mu, 0.0], [0.0, 0.0, mu]])


def _stress0(stress0):
    s = np.zeros(3) if stress0 is None else np.array(stress0, float).reshape(3)
    if not np.all(np.isfinite(s)):
        raise InputError(f"initial stress must be finite, got {s!r}")
    return s


class LinearElastic:
    """Isotropic linear elasticity in plane strain, ``σ = σ0 + C ε``.

    Parameters
    ----------
    young : float
        Young's modulus E [Pa].
    poisson : float
        Poisson's ratio ν, in (-1, 0.5).
    stress0 : (3,) array, optional
        Initial (committed) stress [Pa], e.g. ``isotropic_stress(sigma3)``.
    """

    def __init__(self, young, poisson, stress0=None):
        self.young = float(young)
        self.poisson = float(poisson)
        self.stiffness = plane_strain_stiffness(self.young, self.poisson)
        self.stress = _stress0(stress0)
        self.strain = np.zeros(3)
        self._trial = None

    def trial(self, dstrain):
        d = np.asarray(dstrain, float).reshape(3)
        stress = self.stress + self.stiffness @ d
        self._trial = (self.strain + d, stress)
        return stress.copy(), self.stiffness.copy()

    def commit(self):
        if self._trial is None:
            raise RuntimeError("commit() called before trial()")
        self.strain, self.stress = self._trial
        self._trial = None

    def fields(self):
        return {}


class HyperbolicElastic:
    """A smooth nonlinear elastic law with a saturating shear response (test law).

    The stress derives from the strain energy (ε: strain since the initial state, Voigt)

    .. math::  W(ε) = σ_0·ε + \\tfrac12 K ε_v^2 + \\frac{τ_{max}^2}{G} \\ln\\cosh\\frac{G g}{τ_{max}},
               \\quad ε_v = ε_{xx}+ε_{yy}, \\quad g = \\sqrt{(ε_{xx}-ε_{yy})^2 + γ_{xy}^2},

    so ``σ = ∂W/∂ε`` and the tangent ``C = ∂²W/∂ε²`` is exact and symmetric. For small strain it
    is plane-strain elasticity with ``K = λ + μ`` and ``G = μ``; the maximum shear stress
    ``(σ1 - σ3)/2`` tends to ``tau_max``. The state is the committed strain.

    Parameters
    ----------
    bulk, shear : float
        ``K`` (plane-strain bulk modulus λ+μ) and ``G`` (shear modulus) [Pa].
    tau_max : float
        Asymptotic shear strength [Pa].
    stress0 : (3,) array, optional
        Initial stress [Pa].
    void_ratio0 : float
        Initial void ratio reported by :meth:`fields` (it follows ε_v).
    max_dstrain : float
        A trial whose increment exceeds this (max norm) raises
        :class:`~yade_fe2.errors.ConvergenceError`, imitating a cell that fails on too large a
        step (for testing step cutback). Infinite by default.
    delay : float
        Seconds to sleep in every trial (for testing restarts of slow runs).
    """

    def __init__(self, bulk, shear, tau_max, stress0=None, void_ratio0=0.17,
                 max_dstrain=math.inf, delay=0.0):
        for name, value in (("bulk", bulk), ("shear", shear), ("tau_max", tau_max)):
            if not (np.isfinite(value) and value > 0):
                raise InputError(f"{name} modulus/strength must be a positive number, got {value!r}")
        if not max_dstrain > 0:
            raise InputError(f"max_dstrain must be > 0, got {max_dstrain!r}")
        self.bulk = float(bulk)
        self.shear = float(shear)
        self.tau_max = float(tau_max)
        self.stress0 = _stress0(stress0)
        self.void_ratio0 = float(void_ratio0)
        self.max_dstrain = float(max_dstrain)
        self.delay = float(delay)
        self.strain = np.zeros(3)
        self.stress = self.stress0.copy()
        self._trial = None

    def response(self, strain):
        """Stress and tangent at the total strain ``strain`` (3,)."""
        e = np.asarray(strain, float)
        K, G, tmax = self.bulk, self.shear, self.tau_max
        k = G / tmax
        ev = e[0] + e[1]
        u = np.array([e[0] - e[1], e[2]])
        g = math.hypot(u[0], u[1])
        x = k * g
        if x < 1e-4:  # series of tanh(x)/x and of (sech²x - tanh(x)/x)/x² about 0
            h = G * (1.0 - x * x / 3.0)
            dh = G * k * k * (-2.0 / 3.0 + 8.0 / 15.0 * x * x)
        else:
            t = math.exp(-2.0 * x)
            sech2 = 4.0 * t / (1.0 + t) ** 2
            h = tmax * math.tanh(x) / g
            dh = (G * sech2 - h) / (g * g)
        A = np.array([[1.0, -1.0, 0.0], [0.0, 0.0, 1.0]])
        one = np.array([1.0, 1.0, 0.0])
        stress = self.stress0 + K * ev * one + A.T @ (h * u)
        tangent = K * np.outer(one, one) + A.T @ (h * np.eye(2) + dh * np.outer(u, u)) @ A
        return stress, tangent

    def trial(self, dstrain):
        d = np.asarray(dstrain, float).reshape(3)
        if self.delay:
            time.sleep(self.delay)
        if not np.all(np.isfinite(d)):
            raise ConvergenceError(f"strain increment {d!r} is not finite", residual=math.inf)
        if np.max(np.abs(d)) > self.max_dstrain:
            raise ConvergenceError(
                f"strain increment {np.max(np.abs(d)):.3g} exceeds max_dstrain {self.max_dstrain:.3g}",
                residual=math.inf,
            )
        strain = self.strain + d
        stress, tangent = self.response(strain)
        self._trial = (strain, stress)
        return stress.copy(), tangent

    def commit(self):
        if self._trial is None:
            raise RuntimeError("commit() called before trial()")
        self.strain, self.stress = self._trial
        self._trial = None

    def fields(self):
        ev = self.strain[0] + self.strain[1]
        return {"void_ratio": (1.0 + self.void_ratio0) * (1.0 + ev) - 1.0}

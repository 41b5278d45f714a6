"""Stress–strain curves of element tests: the shared CSV columns and their summary figures.

GEM (:mod:`yade_fe2.gem`) and YADE's dynamic DEM (:mod:`yade_fe2.dem`) write the same columns so
that their curves can be overlaid directly. Conventions: Voigt ``(xx, yy, xy)``, stresses in Pa
and strains dimensionless, tension positive (compression negative), engineering shear strain
``gxy = 2 eps_xy``. The volumetric strain follows the paper, ``ev = 1 - V/V0`` (contraction
positive). Principal stresses ``s1 <= s2`` (s1 the most compressive).
"""
import csv
import math
import os

import numpy as np

from .errors import InputError

#: Columns of a curve CSV, with units.
COLUMNS = (
    ("step", "-"), ("exx", "-"), ("eyy", "-"), ("gxy", "-"),
    ("sxx", "Pa"), ("syy", "Pa"), ("sxy", "Pa"),
    ("p", "Pa"), ("q", "Pa"), ("stress_ratio", "-"), ("ev", "-"), ("gamma_max", "-"),
    ("coordination", "-"), ("sliding_fraction", "-"), ("void_ratio", "-"),
    ("iterations", "-"), ("residual", "-"), ("wall_time", "s"),
)
NAMES = tuple(name for name, _ in COLUMNS)


def principal(stress):
    """Principal values ``(s1, s2)``, ``s1 <= s2``, of Voigt stresses ``(..., 3)``."""
    s = np.asarray(stress, float)
    c = 0.5 * (s[..., 0] + s[..., 1])
    r = np.hypot(0.5 * (s[..., 0] - s[..., 1]), s[..., 2])
    return c - r, c + r


def derived(strain, stress, area_ratio):
    """The invariants of one state.

    Parameters
    ----------
    strain, stress : (3,) arrays
        Total strain since the start of the test and current stress (Voigt).
    area_ratio : float
        ``V/V0``.

    Returns
    -------
    dict
        ``p`` (mean stress, compression positive), ``q`` (s2 - s1 >= 0), ``stress_ratio``
        (s1/s2: σ1/σ3 of a compressed state, >= 1), ``ev`` and ``gamma_max``
        (``sqrt((exx-eyy)**2 + gxy**2)``).
    """
    s1, s2 = principal(stress)
    e = np.asarray(strain, float)
    return {
        "p": -0.5 * (s1 + s2),
        "q": s2 - s1,
        "stress_ratio": s1 / s2 if s2 != 0 else math.nan,
        "ev": 1.0 - area_ratio,
        "gamma_max": math.hypot(e[0] - e[1], e[2]),
    }


class CurveWriter:
    """Append rows of ``columns`` (default :data:`NAMES`, an element test's) to a CSV file,
    flushed after each row.

    A resumed test opens the file with ``append=True`` and continues it.
    """

    def __init__(self, path, append=False, columns=NAMES):
        os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
        fresh = not (append and os.path.exists(path))
        self.path = path
        self.columns = tuple(columns)
        self._file = open(path, "w" if fresh else "a", newline="")
        self._writer = csv.writer(self._file)
        if fresh:
            self._writer.writerow(self.columns)
            self._file.flush()

    def write(self, row):
        """Write one row given as a dict with every name of ``columns``."""
        self._writer.writerow([repr(float(row[n])) if n != "step" else int(row[n]) for n in self.columns])
        self._file.flush()

    def close(self):
        self._file.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def read_curve(path):
    """Read a curve CSV (an element test's, of :data:`NAMES`, or an FE² case's) into a dict of float
    arrays keyed by its columns."""
    with open(path, newline="") as f:
        reader = csv.DictReader(f)
        rows = list(reader)
    return {n: np.array([float(r[n]) for r in rows]) for n in reader.fieldnames}


def _slope(x, y):
    """Least-squares slope of ``y`` over ``x``, its sums added in order: the same bits on every
    machine (``np.polyfit`` goes through LAPACK, whose OpenBLAS kernels differ by processor)."""
    dx = x - np.add.accumulate(x)[-1] / len(x)
    dy = y - np.add.accumulate(y)[-1] / len(y)
    return float(np.add.accumulate(dx * dy)[-1] / np.add.accumulate(dx * dx)[-1])


def biaxial_summary(curve, fit_strain=2.5e-4):
    """Figures of a drained biaxial curve (σ_xx held, ε_yy compressive).

    The initial Young's modulus and Poisson's ratio assume isotropic linear elasticity in plane
    strain, fitted over the points with ``|eyy - eyy0| <= fit_strain``:
    ``E' = Δσyy/Δεyy = E/(1-ν²)`` and ``ν' = -Δεxx/Δεyy = ν/(1-ν)``.

    Returns
    -------
    dict
        ``young`` [Pa], ``poisson``, ``young_2d`` (E'), ``poisson_2d`` (ν'),
        ``peak_stress_ratio`` (max σ1/σ3), ``peak_axial_strain``, ``peak_friction_deg``
        (mobilised angle ``asin((R-1)/(R+1))`` at the peak), ``final_ev``.
    """
    eyy = curve["eyy"] - curve["eyy"][0]
    exx = curve["exx"] - curve["exx"][0]
    syy = curve["syy"] - curve["syy"][0]
    sel = np.abs(eyy) <= fit_strain
    if sel.sum() < 2:
        sel = np.arange(len(eyy)) < 2
    young_2d = _slope(eyy[sel], syy[sel])
    poisson_2d = -_slope(eyy[sel], exx[sel])
    poisson = poisson_2d / (1.0 + poisson_2d)
    ratio = curve["stress_ratio"]
    k = int(np.nanargmax(ratio))
    r = float(ratio[k])
    return {
        "young": young_2d * (1.0 - poisson**2),
        "poisson": poisson,
        "young_2d": young_2d,
        "poisson_2d": poisson_2d,
        "peak_stress_ratio": r,
        "peak_axial_strain": float(-eyy[k]),
        "peak_friction_deg": math.degrees(math.asin((r - 1.0) / (r + 1.0))),
        "final_ev": float(curve["ev"][-1]),
    }


def undrained_summary(curve, fit_strain=2.5e-4, liquefied_ratio=0.05):
    """Figures of an undrained (constant-volume) biaxial curve: ``ε_yy`` compressive, the area
    held, ``γ_xy = 0``.

    For a dry cell this is the effective stress path of an undrained test of the saturated soil
    with incompressible grains and water. The initial shear modulus assumes isotropic linear
    elasticity, fitted over ``|eyy - eyy0| <= fit_strain``: ``G = Δq / (2 Δγmax)`` with
    ``γmax = |εxx - εyy|`` (plane strain pure shear). A loose cell can lose its mean stress
    (static liquefaction): the cell is *liquefied* once ``p <= liquefied_ratio × p0`` (a pore
    pressure ratio ``r_u = 1 - p/p0`` of 0.95 by default); the stress ratio of such vanishing
    stresses means nothing, so its peak is taken over the rows above that.

    Returns
    -------
    dict
        ``shear_modulus`` [Pa], ``initial_p`` [Pa], ``peak_q`` [Pa] and ``peak_q_axial_strain``,
        ``peak_stress_ratio`` (max σ1/σ3 where not liquefied) with ``peak_axial_strain`` and
        ``peak_friction_deg``, ``min_p`` and ``min_p_axial_strain`` (where the path turns from
        contractive to dilative, if it does), ``liquefied_axial_strain`` (the first liquefied
        row's, or None), ``final_p``, ``final_q``, ``max_ev`` (max ``|εv|``: the volume held).
    """
    eyy = -(curve["eyy"] - curve["eyy"][0])
    gamma = curve["gamma_max"] - curve["gamma_max"][0]
    q = curve["q"]
    p = curve["p"]
    sel = np.abs(eyy) <= fit_strain
    if sel.sum() < 2:
        sel = np.arange(len(eyy)) < 2
    liquefied = p <= liquefied_ratio * p[0]
    ratio = np.where(liquefied, np.nan, curve["stress_ratio"])
    k = int(np.nanargmax(ratio))
    kq = int(np.argmax(q))
    kp = int(np.argmin(p))
    r = float(ratio[k])
    return {
        "shear_modulus": 0.5 * _slope(gamma[sel], q[sel] - q[0]),
        "initial_p": float(p[0]),
        "peak_q": float(q[kq]),
        "peak_q_axial_strain": float(eyy[kq]),
        "peak_stress_ratio": r,
        "peak_axial_strain": float(eyy[k]),
        "peak_friction_deg": math.degrees(math.asin((r - 1.0) / (r + 1.0))),
        "min_p": float(p[kp]),
        "min_p_axial_strain": float(eyy[kp]),
        "liquefied_axial_strain": float(eyy[np.argmax(liquefied)]) if liquefied.any() else None,
        "final_p": float(p[-1]),
        "final_q": float(q[-1]),
        "max_ev": float(np.max(np.abs(curve["ev"]))),
    }


#: The shear modes of a cyclic test: ``"axial"`` cycles ``ε_yy`` with the area held (pure
#: shear, the 2D cyclic triaxial test), ``"simple"`` cycles ``γ_xy`` with ``ε_xx = ε_yy`` held
#: so that the area stays (cyclic simple shear).
CYCLIC_SHEARS = ("axial", "simple")


def check_cyclic(amplitude, cycles, steps_per_cycle, liquefied_ratio, shear, per_name="steps_per_cycle",
                 stress_ratio=False):
    """Raise InputError unless these are the parameters of a cyclic test (GEM's or DEM's):
    ``shear`` of :data:`CYCLIC_SHEARS`, ``amplitude`` of the driven strain in (0, 0.05] (with
    ``stress_ratio``: the cyclic stress ratio ``τ_a/p0`` of a stress-controlled test, in (0, 1)),
    positive integers ``cycles`` and ``steps_per_cycle`` (named ``per_name``; a multiple of 4)
    and ``liquefied_ratio`` in (0, 1)."""
    if shear not in CYCLIC_SHEARS:
        raise InputError(f"shear must be one of {', '.join(map(repr, CYCLIC_SHEARS))} (εyy cycled with the area "
                         f"held, or γxy cycled: simple shear), got {shear!r}")
    driven = "axial strain εyy" if shear == "axial" else "shear strain γxy"
    number = not isinstance(amplitude, bool) and isinstance(amplitude, (int, float, np.floating))
    if stress_ratio:
        if not (number and math.isfinite(amplitude) and 0 < amplitude < 1):
            raise InputError(f"stress_ratio (the cyclic stress ratio τa/p0) must be in (0, 1), e.g. 0.2, "
                             f"got {amplitude!r}")
    elif not (number and math.isfinite(amplitude) and 0 < amplitude <= 0.05):
        raise InputError(f"amplitude (of the {driven}) must be in (0, 0.05], e.g. 1e-3, got {amplitude!r}")
    for name, v in (("cycles", cycles), (per_name, steps_per_cycle)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
            raise InputError(f"{name} must be a positive integer, got {v!r}")
    if steps_per_cycle % 4:
        raise InputError(f"{per_name} must be a multiple of 4 (a quarter cycle from 0 to the amplitude), "
                         f"got {steps_per_cycle!r}")
    if not (0 < liquefied_ratio < 1):
        raise InputError(f"liquefied_ratio (p/p0 at liquefaction) must be in (0, 1), got {liquefied_ratio!r}")


def cyclic_path(amplitude, cycles, steps_per_cycle, shear="axial"):
    """The driven strain of the rows of a strain-controlled cyclic test: a triangular wave of
    ``amplitude`` (> 0), ``steps_per_cycle`` (a multiple of 4) equal steps per cycle,
    ``cycles * steps_per_cycle + 1`` values from 0. ``shear="axial"``: ``ε_yy``, compression first
    (0 → -amplitude → +amplitude → 0); ``"simple"``: ``γ_xy``, positive first."""
    quarter = steps_per_cycle // 4
    t = np.arange(cycles * steps_per_cycle + 1) % steps_per_cycle / quarter  # 0..4 within a cycle
    wave = np.where(t <= 1, t, np.where(t <= 3, 2.0 - t, t - 4.0))
    return (-amplitude if shear == "axial" else amplitude) * wave


def cyclic_shear(curve, shear="axial"):
    """The shear stress and strain of a cyclic test's loops: ``τ = (σxx - σyy)/2`` and
    ``γ = εxx - εyy`` (since the first row) for ``shear="axial"`` (both positive in axial
    compression), ``τ = σxy`` and ``γ = γxy`` for ``"simple"``."""
    if shear == "axial":
        return (0.5 * (curve["sxx"] - curve["syy"]),
                (curve["exx"] - curve["exx"][0]) - (curve["eyy"] - curve["eyy"][0]))
    return np.asarray(curve["sxy"], float), curve["gxy"] - curve["gxy"][0]


def cyclic_summary(curve, steps_per_cycle, liquefied_ratio=0.05, shear="axial"):
    """Figures of a strain-controlled cyclic undrained (constant-volume) curve, rows on
    :func:`cyclic_path` (its first ``steps_per_cycle + 1`` rows the first cycle, and so on).

    With τ and γ of :func:`cyclic_shear`, the work of a cycle per unit area is the area of its
    loop ``∮ τ dγ`` (at constant volume ``σ:dε = τ dγ``). Per complete cycle: the amplitudes
    ``τ_a = (τmax - τmin)/2`` and ``γ_a``, the secant shear modulus ``G = τ_a/γ_a``, the damping
    ratio ``D = ∮ τ dγ / (4π W)`` with ``W = τ_a γ_a / 2``, and the pore pressure ratio
    ``r_u = 1 - p/p0`` at its end (for dry grains, the pore pressure of the saturated soil with
    incompressible grains and water). The cell is liquefied once ``p <= liquefied_ratio × p0``
    (``r_u`` 0.95 by default).

    Returns
    -------
    dict
        ``initial_p``, ``cycles_done`` (complete cycles), ``cycles`` (per cycle: ``cycle``,
        ``tau_amplitude`` [Pa], ``stress_ratio_amplitude`` (``τ_a/p0``, the cyclic stress ratio),
        ``gamma_amplitude``, ``shear_modulus`` [Pa], ``damping_ratio``, ``p_end`` [Pa], ``ru_end``,
        ``ru_max``), ``liquefied_row``, ``liquefied_cycle`` (the fractional cycle of the first
        liquefied row, or None), ``max_ru``, ``final_p``, ``max_ev``.
    """
    p = curve["p"]
    p0 = float(p[0])
    tau, gamma = cyclic_shear(curve, shear)
    m = int(steps_per_cycle)
    rows = []
    for c in range((len(p) - 1) // m):
        sel = slice(c * m, (c + 1) * m + 1)
        t, g = tau[sel], gamma[sel]
        ta, ga = 0.5 * (t.max() - t.min()), 0.5 * (g.max() - g.min())
        work = float(np.add.accumulate(0.5 * (t[1:] + t[:-1]) * np.diff(g))[-1])
        rows.append({"cycle": c + 1, "tau_amplitude": float(ta), "stress_ratio_amplitude": float(ta / p0),
                     "gamma_amplitude": float(ga), "shear_modulus": float(ta / ga) if ga > 0 else math.nan,
                     "damping_ratio": work / (2.0 * math.pi * ta * ga) if ta * ga > 0 else math.nan,
                     "p_end": float(p[(c + 1) * m]), "ru_end": float(1.0 - p[(c + 1) * m] / p0),
                     "ru_max": float(1.0 - p[sel].min() / p0)})
    liquefied = p <= liquefied_ratio * p0
    first = int(np.argmax(liquefied)) if liquefied.any() else None
    return {"initial_p": p0, "cycles_done": len(rows), "cycles": rows, "liquefied_row": first,
            "liquefied_cycle": None if first is None else first / m,
            "max_ru": float(1.0 - p.min() / p0), "final_p": float(p[-1]),
            "max_ev": float(np.max(np.abs(curve["ev"])))}

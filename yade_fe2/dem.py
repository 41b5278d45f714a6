"""Reference element tests of a cell with YADE's dynamic DEM (Cundall–Strack), to compare with GEM.

:func:`biaxial` runs a drained biaxial test of a periodic cell, :func:`undrained` an undrained
(constant-volume) one (the cell's velocity gradient ``diag(-L_yy, L_yy)``, no servo), and
:func:`cyclic` a strain-controlled cyclic undrained one (the same, ``L_yy`` reversed at the
amplitude; or ``γ_xy`` cycled by a symmetric ``L_xy``, cyclic simple shear), and
:func:`constant_volume_path` the same along any given path of the driven strain (a GEM
stress-controlled test's, replayed). The drained test: ``ε_yy`` driven compressive at a constant (engineering) rate, ``σ_xx`` held at the lateral
stress and ``σ_xy = 0`` by a servo on the symmetric velocity gradient of the cell (no cell
rotation), ``ε_zz = 0``. The contact law is
the cell's (linear springs of constant kn, kt; Coulomb friction; see :mod:`yade_fe2.yadeio`),
with Cundall's local ("state") damping of the grain motion.

The rate is set by the inertial number ``I = ε̇ d_mean sqrt(ρ/σ3)`` (default ``1e-4``, in the
rate-independent range of a 200-grain cell up to the first peak, see ``docs/method.md`` §5).

The lateral servo is a PI controller, updated every ``servo_interval`` steps on the 2D stress
``σ`` (per area × thickness), for ab = xx and xy::

    ε̇_ab ← ε̇_ab - (2/(a τ)) Δe_ab - (1/(a τ²)) e_ab Δt,      e_ab = (σ_ab - σ*_ab) / σ3

with ``a`` the affine (Voigt) stiffness of that component over σ3, recomputed at every record
from the current contacts (an upper bound of the true stiffness, so the loop is never faster
than designed), and the loop time constant ``τ`` (default :data:`SERVO_TAU` servo intervals).
With the affine stiffness the closed loop has a double pole at ``-1/τ``; the integral term
removes the drift of σ_xx that ε̇_yy causes. The axial rate ramps up linearly over
``RAMP × τ`` so that the servo follows from the first step: the lateral stress stays within a
few 1e-4 of its target before the peak, which the initial Poisson's ratio needs.
YADE's cell integration applies the velocity gradient affinely to the grains
(``Cell.homoDeform``), so the stress answers the servo at once.

Curves have the columns of :data:`yade_fe2.curves.COLUMNS`; strains are relative to the start
of the test, from the cell deformation ``F`` (``exx = F_xx - 1``, ``eyy = F_yy - 1``,
``gxy = F_xy + F_yx``, ``ev = 1 - det F``); stresses are Love–Weber sums of the contact forces
(:func:`yade_fe2.structure.love_stress`); ``iterations`` are DEM steps since the previous row,
``residual`` YADE's unbalanced force ratio.

.. warning:: :func:`biaxial` resets YADE's process-wide ``Omega``.
"""
from __future__ import annotations

import math
import time

import numpy as np

from . import curves, structure
from .errors import InputError

__all__ = ["biaxial", "undrained", "cyclic", "record_strains", "affine_stiffness", "rate_from_inertial_number"]


#: Default servo time constant, in servo intervals.
SERVO_TAU = 4.0
#: The axial rate ramps up linearly over this many servo time constants.
RAMP = 10.0


def rate_from_inertial_number(cell, inertial_number, pressure, density):
    """The strain rate [1/s] of inertial number ``I = ε̇ d_mean sqrt(ρ/p)``."""
    d = 2.0 * float(np.mean(cell.radii))
    return inertial_number / (d * math.sqrt(density / pressure))


def affine_stiffness(cell):
    """Affine (Voigt) stiffness of the cell's contacts, ``(C_xxxx, C_yyyy, C_xyxy)`` [Pa].

    Contact relative displacement ``Δu = ε l`` for a uniform strain ``ε`` (tensor), force
    ``kn (n·Δu) n + kt (t·Δu) t``, stress ``(1/V) Σ Δf ⊗ l``; sliding is ignored, so this bounds
    the true incremental stiffness from above. ``C_xyxy = Δσ_xy/Δε_xy`` for the tensor shear ε_xy.
    """
    lb = structure.load_bearing(cell)
    if not lb.any():
        return np.zeros(3)
    l = cell.branch_vectors()[lb]
    n = l / np.linalg.norm(l, axis=1)[:, None]
    t = np.column_stack([-n[:, 1], n[:, 0]])
    m = cell.material
    out = []
    for eps, (i, j) in ((np.array([[1.0, 0], [0, 0]]), (0, 0)), (np.array([[0, 0], [0, 1.0]]), (1, 1)),
                        (np.array([[0, 1.0], [1.0, 0]]), (0, 1))):
        du = l @ eps.T
        df = (m.kn * np.einsum("ij,ij->i", n, du))[:, None] * n + (m.kt * np.einsum("ij,ij->i", t, du))[:, None] * t
        ds = structure.sum_of_outer(df, l) / cell.volume
        out.append(0.5 * (ds[i, j] + ds[j, i]))
    return np.array(out)


def record_strains(axial_strain, n_records, fit_strain=2.5e-4):
    """Axial strains (positive, compressive) at which :func:`biaxial` writes rows.

    ``n_records`` values from 0 to ``axial_strain``: a quarter (and at least enough for 5 rows
    beyond the origin within ``fit_strain``, the window of the initial modulus fit) evenly spaced
    up to ``e1 = min(axial_strain/20, 4 fit_strain)``, the rest geometrically spaced from ``e1`` on.
    """
    e1 = min(axial_strain / 20.0, 4.0 * fit_strain)
    n1 = min(max(n_records // 4, math.ceil(5.5 * e1 / fit_strain)), n_records - 2)
    first = np.linspace(0.0, e1, n1 + 1)
    rest = np.geomspace(e1, axial_strain, n_records - n1)[1:]
    return np.concatenate([first, rest])


def _mean_pressure(cell, pressure):
    """``pressure`` checked, or the cell's mean stress if None (compression positive)."""
    if pressure is None:
        pressure = -0.5 * float(np.sum(structure.love_stress(cell)[:2])) if len(cell.contacts) else float("nan")
        if not pressure > 0:
            raise InputError("the cell is not in compression: give pressure explicitly")
    if not (math.isfinite(pressure) and pressure > 0):
        raise InputError(f"pressure must be a positive number [Pa] (compression positive), got {pressure!r}")
    return float(pressure)


def _validate_strain(axial_strain, n_records):
    if not (isinstance(axial_strain, (int, float)) and 0 < axial_strain <= 0.5):
        raise InputError(f"axial_strain must be in (0, 0.5], got {axial_strain!r}")
    if not (isinstance(n_records, (int, np.integer)) and n_records >= 10):
        raise InputError(f"n_records must be an integer >= 10, got {n_records!r}")


def _validate(cell, lateral_stress, strain_rate, inertial_number, damping, servo_interval, density):
    if cell.n_grains == 0 or len(cell.contacts) == 0:
        raise InputError("the cell has no contacts: pack it first (yade-fe2 pack)")
    if lateral_stress is not None and not (math.isfinite(lateral_stress) and lateral_stress > 0):
        raise InputError(
            f"lateral_stress must be a positive number [Pa] (a compression, σ_xx = -lateral_stress), "
            f"got {lateral_stress!r}"
        )
    if strain_rate is not None and not (math.isfinite(strain_rate) and strain_rate > 0):
        raise InputError(f"strain_rate must be a positive number [1/s], got {strain_rate!r}")
    if not (math.isfinite(inertial_number) and 0 < inertial_number <= 0.1):
        raise InputError(f"inertial_number must be in (0, 0.1] (quasi-static), got {inertial_number!r}")
    if not (0.0 <= damping < 1.0):
        raise InputError(f"damping must be in [0, 1), got {damping!r}")
    if not (isinstance(servo_interval, (int, np.integer)) and servo_interval >= 1):
        raise InputError(f"servo_interval must be a positive integer, got {servo_interval!r}")
    if not (math.isfinite(density) and density > 0):
        raise InputError(f"density must be a positive number [kg/m³], got {density!r}")


def biaxial(cell, axial_strain=0.1, lateral_stress=None, strain_rate=None, *, inertial_number=1e-4,
            damping=0.2, n_records=100, out=None, density=2650.0, dt=None, servo_interval=10,
            servo_tau=None, consolidation_tol=2e-3, max_unbalanced=1e-2, fit_strain=2.5e-4,
            progress=None):
    """Drained biaxial test of ``cell`` with YADE's dynamic DEM.

    Parameters
    ----------
    cell : Cell
        A cell in equilibrium (e.g. from :func:`yade_fe2.packing.pack_cell`); not modified.
    axial_strain : float
        Final compressive axial strain ``-ε_yy`` (e.g. 0.1).
    lateral_stress : float, optional
        Confining stress σ3 [Pa], compression positive: σ_xx is held at ``-lateral_stress``.
        Default: the cell's current ``-σ_xx``. If the cell is not at the isotropic stress σ3 it is
        first consolidated to it (not part of the curve).
    strain_rate : float, optional
        Axial strain rate [1/s]; default from ``inertial_number``.
    inertial_number : float
        ``I = ε̇ d_mean sqrt(ρ/σ3)`` giving the default rate.
    damping : float
        Cundall's local damping of NewtonIntegrator.
    n_records : int
        Rows of the curve (see :func:`record_strains`: dense at small strain).
    out : str, optional
        CSV path for the curve (written row by row with :class:`~yade_fe2.curves.CurveWriter`).
    density, dt :
        Grain density [kg/m³] and time step [s] (default :func:`yade_fe2.yadeio.critical_timestep`).
    servo_interval : int
        DEM steps between servo updates (and the finest resolution of the records).
    servo_tau : float, optional
        Time constant of the lateral servo [s] (see the module docstring).
    consolidation_tol, max_unbalanced : float
        Tolerances of the initial consolidation (relative stress, unbalanced force).
    fit_strain : float
        Strain window of the initial modulus fit (:func:`yade_fe2.curves.biaxial_summary`).
    progress : callable, optional
        Called with each row dict.

    Returns
    -------
    dict
        ``curve`` (dict of arrays keyed by :data:`yade_fe2.curves.NAMES`), ``summary`` (the figures
        of :func:`yade_fe2.curves.biaxial_summary` plus ``wall_time``, ``record_time`` (the part of
        it spent reading the scene for the rows: contacts, stress, fabric), ``dem_steps``, ``dt``,
        ``strain_rate``, ``inertial_number``, ``lateral_stress``, ``max_lateral_error`` (max
        ``|σxx + σ3|/σ3`` over the rows), ``max_shear_error`` (max ``|σxy|/σ3``), ``n_grains``)
        and ``path`` (the CSV or None).
    """
    if lateral_stress is None:
        lateral_stress = -float(structure.love_stress(cell)[0]) if len(cell.contacts) else float("nan")
        if not lateral_stress > 0:
            raise InputError("the cell is not in compression (σ_xx >= 0): give lateral_stress explicitly")
    _validate_strain(axial_strain, n_records)
    res = _element_test(cell, -record_strains(axial_strain, n_records, fit_strain), lateral_stress, strain_rate,
                        False, inertial_number=inertial_number, damping=damping, out=out, density=density, dt=dt,
                        servo_interval=servo_interval, servo_tau=servo_tau, consolidation_tol=consolidation_tol,
                        max_unbalanced=max_unbalanced, progress=progress)
    res["summary"].update(curves.biaxial_summary(res["curve"], fit_strain=fit_strain),
                          lateral_stress=float(lateral_stress), axial_strain=float(axial_strain))
    return res


def undrained(cell, axial_strain=0.1, pressure=None, strain_rate=None, *, inertial_number=1e-4,
              damping=0.2, n_records=100, out=None, density=2650.0, dt=None, consolidation_tol=2e-3,
              max_unbalanced=1e-2, fit_strain=2.5e-4, progress=None):
    """Undrained (constant-volume) biaxial test of ``cell`` with YADE's dynamic DEM: after an
    isotropic consolidation to ``pressure`` (default: the cell's mean stress), ``ε_yy`` driven
    compressive at a constant engineering rate with the cell's velocity gradient
    ``diag(-L_yy, L_yy)``: its trace is zero, so the cell's area stays the same, and
    ``γ_xy = 0`` (the GEM test :func:`yade_fe2.elementtests.undrained`).

    Parameters as :func:`biaxial` (``pressure`` in place of ``lateral_stress``; no servo).

    Returns
    -------
    dict
        ``curve``, ``summary`` (the figures of :func:`yade_fe2.curves.undrained_summary` plus
        ``wall_time``, ``record_time``, ``dem_steps``, ``dt``, ``strain_rate``,
        ``inertial_number``, ``pressure``, ``max_shear_stress`` (max ``|σxy|/p0``),
        ``n_grains``) and ``path``.
    """
    pressure = _mean_pressure(cell, pressure)
    _validate_strain(axial_strain, n_records)
    res = _element_test(cell, -record_strains(axial_strain, n_records, fit_strain), pressure, strain_rate,
                        True, inertial_number=inertial_number, damping=damping, out=out, density=density, dt=dt,
                        servo_interval=10, servo_tau=None, consolidation_tol=consolidation_tol,
                        max_unbalanced=max_unbalanced, progress=progress)
    res["summary"].update(curves.undrained_summary(res["curve"], fit_strain=fit_strain), pressure=float(pressure),
                          axial_strain=float(axial_strain))
    return res


def cyclic(cell, amplitude=1e-3, cycles=10, points_per_cycle=40, pressure=None, strain_rate=None, *,
           inertial_number=1e-4, damping=0.2, out=None, density=2650.0, dt=None, consolidation_tol=2e-3,
           max_unbalanced=1e-2, stop_at_liquefaction=True, liquefied_ratio=0.05, shear="axial", progress=None):
    """Strain-controlled cyclic undrained (constant-volume) biaxial test of ``cell`` with YADE's
    dynamic DEM, the counterpart of :func:`yade_fe2.elementtests.cyclic`: after an isotropic
    consolidation to ``pressure`` (default: the cell's mean stress), ``ε_yy`` follows the
    triangular wave of :func:`yade_fe2.curves.cyclic_path` (compression first) at a constant
    engineering rate, reversed at ±``amplitude``, with the velocity gradient ``diag(-L_yy, L_yy)``
    (the area held, ``γ_xy = 0``); with ``shear="simple"`` (cyclic simple shear) ``γ_xy`` follows
    it, positive first, driven by a symmetric velocity gradient with a zero diagonal (the rate,
    and the inertial number, are then those of γxy). A row is written at each of the
    ``points_per_cycle`` (a multiple of 4) points of a cycle, so that the curve overlays GEM's of
    as many steps per cycle; the test stops at the first row with ``p <= liquefied_ratio × p0``
    unless ``stop_at_liquefaction`` is False.

    Other parameters as :func:`biaxial`.

    Returns
    -------
    dict
        ``curve``, ``summary`` (the figures of :func:`yade_fe2.curves.cyclic_summary` plus
        ``wall_time``, ``record_time``, ``dem_steps``, ``dt``, ``strain_rate``,
        ``inertial_number``, ``pressure``, ``amplitude``, ``shear``, ``max_shear_stress`` (max
        ``|σxy|/p0``, of the axial shear only), ``n_grains``) and
        ``path``.
    """
    curves.check_cyclic(amplitude, cycles, points_per_cycle, liquefied_ratio, shear, "points_per_cycle")
    pressure = _mean_pressure(cell, pressure)
    res = _element_test(cell, curves.cyclic_path(amplitude, cycles, points_per_cycle, shear), pressure, strain_rate,
                        True, inertial_number=inertial_number, damping=damping, out=out, density=density, dt=dt,
                        servo_interval=10, servo_tau=None, consolidation_tol=consolidation_tol,
                        max_unbalanced=max_unbalanced, progress=progress,
                        stop_ratio=liquefied_ratio if stop_at_liquefaction else None, shear=shear == "simple")
    c = res["curve"]
    res["summary"].update(curves.cyclic_summary(c, points_per_cycle, liquefied_ratio, shear), pressure=float(pressure),
                          amplitude=float(amplitude), cycles_asked=int(cycles), steps_per_cycle=int(points_per_cycle),
                          shear=shear,
                          stopped_at_liquefaction=bool(stop_at_liquefaction and c["p"][-1] <= liquefied_ratio * c["p"][0]))
    return res


def cyclic_stress(cell, stress_ratio=0.2, cycles=20, points_per_cycle=40, pressure=None, strain_rate=None, *,
                  inertial_number=1e-4, damping=0.2, out=None, density=2650.0, dt=None, consolidation_tol=2e-3,
                  max_unbalanced=1e-2, strain_limit=0.05, stop_at_liquefaction=True, liquefied_ratio=0.05,
                  shear="axial", progress=None):
    """Stress-controlled cyclic undrained (constant-volume) test of ``cell`` with YADE's dynamic
    DEM, the counterpart of :func:`yade_fe2.elementtests.cyclic_stress`: after an isotropic
    consolidation to ``pressure``, the driven strain (``ε_yy`` with the area held, or ``γ_xy``)
    goes at a constant rate in the sense that moves τ (:func:`yade_fe2.curves.cyclic_shear`)
    towards its next target on the triangular wave of ``stress_ratio × p0`` (positive first),
    reversing where τ reaches ±τa; a row is written where τ reaches each of the
    ``points_per_cycle`` targets of a cycle. Liquefaction, the first of: ``p <= liquefied_ratio
    × p0`` (the test stops there unless ``stop_at_liquefaction`` is False), a double amplitude
    of the driven strain over the last cycle's rows of ``strain_limit`` (it stops), or flow: the
    driven strain moves by ``strain_limit`` without τ reaching its next target (it stops).

    Other parameters as :func:`cyclic`. Returns ``curve``, ``summary`` (as :func:`cyclic`'s,
    with ``stress_ratio``, ``strain_limit``, ``liquefaction_criterion`` and
    ``liquefaction_cycle`` as in GEM's, and ``max_stress_error``: max ``|τ - τ*|/p0`` over the
    rows, the overshoot of the rows' checks) and ``path``."""
    curves.check_cyclic(stress_ratio, cycles, points_per_cycle, liquefied_ratio, shear, "points_per_cycle",
                        stress_ratio=True)
    if isinstance(strain_limit, bool) or not isinstance(strain_limit, (int, float)) or not 0 < strain_limit <= 0.5:
        raise InputError(f"strain_limit must be in (0, 0.5], got {strain_limit!r}")
    pressure = _mean_pressure(cell, pressure)
    wave = curves.cyclic_path(stress_ratio * pressure, cycles, points_per_cycle, "simple")
    res = _element_test(cell, wave, pressure, strain_rate, True, inertial_number=inertial_number, damping=damping,
                        out=out, density=density, dt=dt, servo_interval=10, servo_tau=None,
                        consolidation_tol=consolidation_tol, max_unbalanced=max_unbalanced, progress=progress,
                        stop_ratio=liquefied_ratio if stop_at_liquefaction else None, shear=shear == "simple",
                        stress_targets=True, strain_limit=float(strain_limit), cycle_rows=points_per_cycle + 1)
    c, s = res["curve"], res["summary"]
    s.update(curves.cyclic_summary(c, points_per_cycle, liquefied_ratio, shear))
    tau = curves.cyclic_shear(c, shear)[0]
    p0 = float(c["p"][0])
    liquefied = c["p"] <= liquefied_ratio * p0  # the first criterion met, where it is met at all
    crit, row = ("pore pressure", int(np.argmax(liquefied))) if liquefied.any() else (s["end"], len(c["p"]) - 1)
    s.update(pressure=float(pressure), stress_ratio=float(stress_ratio), strain_limit=float(strain_limit),
             cycles_asked=int(cycles), steps_per_cycle=int(points_per_cycle), shear=shear,
             liquefaction_criterion=crit, liquefaction_cycle=None if crit is None else row / points_per_cycle,
             max_stress_error=float(np.max(np.abs(tau[1:] - wave[1:len(tau)])) / p0) if len(tau) > 1 else 0.0,
             stopped_at_liquefaction=crit is not None and len(c["p"]) < len(wave))
    return res


def constant_volume_path(cell, path, pressure=None, strain_rate=None, *, inertial_number=1e-4, damping=0.2, out=None,
                         density=2650.0, dt=None, consolidation_tol=2e-3, max_unbalanced=1e-2, shear="axial",
                         progress=None):
    """YADE DEM along a given path of the driven strain at constant volume, the control of
    :func:`cyclic` with the row targets given: ``path`` holds ``ε_yy`` (``shear="axial"``) or
    ``γ_xy`` (``"simple"``) at the rows, from 0, each different from the one before; the rate
    is constant between them. Replaying the strains that a stress-controlled GEM test found
    (:func:`yade_fe2.elementtests.cyclic_stress`, its curve's ``eyy`` or ``gxy``) checks its
    stresses against DEM's on the same packing.

    Other parameters as :func:`cyclic`. Returns ``curve`` (a row at each value of ``path``),
    ``summary`` (as :func:`cyclic`'s before its cycle figures, plus ``pressure`` and ``shear``)
    and ``path`` (the CSV)."""
    if shear not in curves.CYCLIC_SHEARS:
        raise InputError(f"shear must be one of {', '.join(map(repr, curves.CYCLIC_SHEARS))}, got {shear!r}")
    targets = np.asarray(path, float).reshape(-1)
    if len(targets) < 2 or not np.all(np.isfinite(targets)) or targets[0] != 0.0 or np.any(np.diff(targets) == 0.0) \
            or np.max(np.abs(targets)) > 0.5:
        raise InputError("path must be finite driven strains at the rows from 0, each different from the one before, "
                         "within ±0.5 (e.g. a GEM curve's eyy or gxy column)")
    pressure = _mean_pressure(cell, pressure)
    res = _element_test(cell, targets, pressure, strain_rate, True, inertial_number=inertial_number, damping=damping,
                        out=out, density=density, dt=dt, servo_interval=10, servo_tau=None,
                        consolidation_tol=consolidation_tol, max_unbalanced=max_unbalanced, progress=progress,
                        shear=shear == "simple")
    res["summary"].update(pressure=float(pressure), shear=shear)
    return res


def _element_test(cell, targets, s3, strain_rate, constant_volume, *, inertial_number, damping, out, density, dt,
                  servo_interval, servo_tau, consolidation_tol, max_unbalanced, progress, stop_ratio=None,
                  shear=False, stress_targets=False, strain_limit=None, cycle_rows=None):
    """The DEM loop of :func:`biaxial` (σ_xx and σ_xy held by the servo at ``-s3`` and 0), of
    :func:`undrained` and :func:`cyclic` (``constant_volume``: ``L_xx = -L_yy``, ``L_xy = 0``, no
    servo), after an isotropic consolidation to ``s3``: ``ε_yy`` is driven at the constant
    engineering rate ``strain_rate`` through the row ``targets`` (from 0, reversing where they
    turn), a row written at each. With ``shear`` (constant volume only) ``γ_xy`` is driven in
    its place by the symmetric ``L_xy = L_yx``, the diagonal zero (simple shear without spin; the
    area changes at second order in the step's increment). With ``stop_ratio`` the test ends at
    the first row with ``p <= stop_ratio × p0``, p0 the first row's. With ``stress_targets``
    (constant volume only) the ``targets`` are values of the shear stress τ of
    :func:`yade_fe2.curves.cyclic_shear` instead: the driven strain goes at the rate in the sense
    that moves τ towards the next target, and a row is written where τ gets there (checked
    every ``servo_interval`` steps); the test ends where the driven strain has moved by
    ``strain_limit`` since the last row (flow) or spans it over the last ``cycle_rows`` rows
    (``summary["end"]``). The caller adds its test's figures to the summary."""
    from . import packing, yadeio

    _validate(cell, s3, strain_rate, inertial_number, damping, servo_interval, density)
    s3 = float(s3)
    if strain_rate is None:
        strain_rate = rate_from_inertial_number(cell, inertial_number, s3, density)
    else:
        inertial_number = strain_rate / rate_from_inertial_number(cell, 1.0, s3, density)
    t0 = time.perf_counter()
    info = yadeio.scene_from_cell(cell, density=density, damping=damping, dt=dt)
    dt = info["dt"]
    yw, yutils, mne = yadeio._yade()
    O = yw.Omega()
    thick = cell.material.thickness
    # consolidation to the isotropic σ3 (immediate if the cell is there and at rest)
    cons_steps, _ = packing.consolidate(
        [-s3, -s3, 0.0], s3, 10.0 * strain_rate, thickness=thick, stress_tol=consolidation_tol,
        max_unbalanced=max_unbalanced, chunk=servo_interval, what="the consolidation before the biaxial test")
    O.cell.velGrad = mne.Matrix3.Zero
    a = None if constant_volume else affine_stiffness(yadeio.cell_from_scene(material=cell.material))[[0, 2]] / s3
    if servo_tau is None:
        servo_tau = SERVO_TAU * servo_interval * dt
    ramp_time = RAMP * servo_tau
    F0 = np.array([[O.cell.trsf[0, 0], O.cell.trsf[0, 1]], [O.cell.trsf[1, 0], O.cell.trsf[1, 1]]])
    F0inv = np.linalg.inv(F0)
    targets = np.asarray(targets, float)
    # the direction of ε_yy (or of τ) towards each row (row 0, at the start, is reached at once)
    heading = np.sign(np.diff(targets, prepend=targets[0] + 1.0))
    # with stress targets: the sense of the driven strain that raises τ (compression in axial shear)
    raises = 1.0 if shear else -1.0
    end, last_driven = None, 0.0
    writer = curves.CurveWriter(out) if out else None
    rows = []
    target = np.array([-s3, 0.0])  # σxx, σxy
    rates = np.zeros(2)  # ε̇xx, ε̇xy (tensor)
    e_prev = None
    steps = 0
    last_row_step = 0
    record_time = 0.0  # in the rows' snapshots of the scene
    k = 0

    def deformation():
        T = O.cell.trsf
        return np.array([[T[0, 0], T[0, 1]], [T[1, 0], T[1, 1]]]) @ F0inv

    try:
        while True:
            F = deformation()
            eyy = F[1, 1] - 1.0
            driven = eyy if not shear else F[0, 1] + F[1, 0]
            if stress_targets:
                sn = yadeio.stress_from_scene(thick)
                measured = sn[2] if shear else 0.5 * (sn[0] - sn[1])
                if k and abs(driven - last_driven) >= strain_limit:
                    end = "flow"
                    break
            else:
                measured = driven
            if heading[k] * (targets[k] - measured) <= (0.0 if stress_targets else 1e-12):
                t_row = time.perf_counter()
                snap = yadeio.cell_from_scene(material=cell.material)
                stress = structure.love_stress(snap)
                strain = np.array([F[0, 0] - 1.0, eyy, F[0, 1] + F[1, 0]])
                row = {"step": k, "exx": strain[0], "eyy": strain[1], "gxy": strain[2],
                       "sxx": stress[0], "syy": stress[1], "sxy": stress[2]}
                row.update(curves.derived(strain, stress, float(np.linalg.det(F))))
                row.update({
                    "coordination": structure.coordination(snap),
                    "sliding_fraction": structure.sliding_fraction(snap),
                    "void_ratio": structure.void_ratio(snap),
                    "iterations": steps - last_row_step,
                    "residual": float(yutils.unbalancedForce()),
                    "wall_time": time.perf_counter() - t0,
                })
                last_row_step, last_driven = steps, driven
                rows.append(row)
                if writer:
                    writer.write(row)
                if progress:
                    progress(row)
                if not constant_volume:
                    a = np.maximum(affine_stiffness(snap)[[0, 2]] / s3, 1e-3)
                record_time += time.perf_counter() - t_row
                k += 1
                if k == len(targets) or (stop_ratio is not None and row["p"] <= stop_ratio * rows[0]["p"]):
                    break
                if stress_targets and strain_limit is not None:
                    span = [r["gxy" if shear else "eyy"] for r in rows[-cycle_rows:]]
                    if max(span) - min(span) >= strain_limit:
                        end = "strain"
                        break
            # steps to the next record (never past it), at most servo_interval
            if stress_targets:
                n = servo_interval
            else:
                dstrain = heading[k] * (targets[k] - driven)
                ramp = max(min(1.0, steps * dt / ramp_time), 0.05)
                n = int(max(1, min(servo_interval, math.ceil(dstrain / (ramp * strain_rate * dt) - 1e-9))))
            if not constant_volume:  # the servo on σxx, σxy
                e = (yadeio.stress_from_scene(thick)[[0, 2]] - target) / s3
                if e_prev is not None:
                    rates -= (2.0 / (a * servo_tau)) * (e - e_prev) + (1.0 / (a * servo_tau**2)) * e * (n * dt)
                e_prev = e
            ramp = min(1.0, (steps + 0.5 * n) * dt / ramp_time)
            sense = heading[k] * raises if stress_targets else heading[k]
            if shear:  # a constant rate of γxy = Fxy + Fyx, whose rate is Lxy (Fxx + Fyy)
                lyy, exx, exy = 0.0, 0.0, sense * ramp * strain_rate / (F[0, 0] + F[1, 1])
            else:
                lyy = sense * ramp * strain_rate / F[1, 1]  # constant engineering rate of ε_yy after the ramp
                exx, exy = (-lyy, 0.0) if constant_volume else (float(rates[0]), float(rates[1]))
            O.cell.velGrad = mne.Matrix3(exx, exy, 0, exy, lyy, 0, 0, 0, 0)
            yadeio.run_steps(n)
            steps += n
    finally:
        if writer:
            writer.close()
    curve = {name: np.array([r[name] for r in rows], float) for name in curves.NAMES}
    summary = {
        "wall_time": time.perf_counter() - t0,
        "record_time": record_time,
        "dem_steps": int(steps),
        "consolidation_steps": int(cons_steps),
        "dt": float(dt),
        "strain_rate": float(strain_rate),
        "inertial_number": float(inertial_number),
        "n_grains": int(cell.n_grains),
    }
    if not constant_volume:
        summary.update(max_lateral_error=float(np.max(np.abs(curve["sxx"] + s3)) / s3),
                       max_shear_error=float(np.max(np.abs(curve["sxy"])) / s3), servo_tau=float(servo_tau))
    elif not shear:  # σxy is held at 0 by the kinematics alone (in simple shear it is the driven one's)
        summary["max_shear_stress"] = float(np.max(np.abs(curve["sxy"])) / s3)
    if stress_targets:
        summary["end"] = end
    return {"curve": curve, "summary": summary, "path": out}

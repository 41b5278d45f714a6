"""Random periodic unit cells of disks, packed isotropically with YADE (paper §4).

:func:`pack_cell` draws ``n`` diameters uniformly in ``[dmin, dmax]``, places the disks without
overlap at a low solid fraction in a square periodic cell, and compacts the cell with YADE's
dynamic DEM (frictionless by default) by a strain-rate servo on the cell (``O.cell.velGrad``,
x and y independently, no shear) until the 2D stress is isotropic at ``p0`` and the packing is in
equilibrium. The contacts then get the material's friction (and, if ``cohesion > 0``, are bonded),
as the paper does: the forces at ``p0`` are unchanged.

The servo, every ``chunk`` DEM steps, sets the symmetric velocity gradient of the cell (no spin)
``ε̇_ab = -g (σ_ab - σ*_ab)/p0`` for ab = xx, yy, xy with the target ``σ* = (-p0, -p0, 0)``
(our 2D stress, per area × thickness, not YADE's per 3D volume), each clipped to ``±ε̇_max``,
the rate of the inertial number ``I_max = ε̇ d_mean sqrt(ρ/p0)``; ``g = GAIN ε̇_max``. It stops
when every ``|σ_ab - σ*_ab|/p0 < stress_tol`` and YADE's unbalanced force ratio is below
``max_unbalanced``. The returned centres are wrapped into the cell (shifts adjusted).

Same inputs and seed give a bitwise identical cell with one OpenMP thread
(``OMP_NUM_THREADS=1``, set by default by :func:`yade_fe2.yadeenv.import_yade`).

.. warning:: :func:`pack_cell` resets YADE's process-wide ``Omega``.
"""
from __future__ import annotations

import math

import numpy as np

from . import structure
from .cell import Cell, Material
from .errors import ConvergenceError, InputError

__all__ = ["pack_cell", "consolidate", "validate_pack_inputs", "initial_cell", "wrap_into_cell", "MIN_GRAINS"]

#: Fewest grains of a packed cell: below it the periodic cell is a few diameters wide and
#: YADE's periodic collider (cell > 2.2 diameters) fails.
MIN_GRAINS = 10


def _positive(name, value, unit):
    try:
        ok = math.isfinite(value) and value > 0
    except TypeError:
        ok = False
    if not ok:
        raise InputError(f"{name} must be a positive number [{unit}], got {value!r}")


def validate_pack_inputs(n, dmin, dmax, material, p0, *, phi0=0.45, packing_friction_deg=0.0,
                         inertial_number=1e-3, damping=0.4, max_unbalanced=1e-3, stress_tol=1e-3,
                         density=2650.0, max_steps=2_000_000):
    """Check every input of :func:`pack_cell`; raise :class:`InputError` saying how to fix it."""
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)):
        raise InputError(f"the number of grains must be an integer, got {n!r}")
    if n < MIN_GRAINS:
        raise InputError(
            f"{n} grains are too few for a periodic cell: use at least {MIN_GRAINS} "
            "(the paper uses 50 to 1600)"
        )
    _positive("dmin (smallest diameter)", dmin, "m")
    _positive("dmax (largest diameter)", dmax, "m")
    if dmax < dmin:
        raise InputError(
            f"the diameter range is empty: dmin = {dmin!r} m > dmax = {dmax!r} m; give dmin <= dmax "
            "(the paper: 0.3e-3 to 0.6e-3 m)"
        )
    if not isinstance(material, Material):
        raise InputError(f"material must be a yade_fe2.Material, got {type(material).__name__}")
    material.validate()
    _positive("p0 (confining pressure, compression positive)", p0, "Pa")
    if not (0.05 <= phi0 <= 0.55):
        raise InputError(f"the initial solid fraction phi0 must be in [0.05, 0.55], got {phi0!r}")
    if not (0.0 <= packing_friction_deg < 90.0):
        raise InputError(f"the packing friction angle must be in [0°, 90°), got {packing_friction_deg!r}°")
    _positive("inertial_number", inertial_number, "-")
    if inertial_number > 0.1:
        raise InputError(f"inertial_number {inertial_number!r} is not quasi-static; use <= 0.1 (default 1e-3)")
    if not (0.0 <= damping < 1.0):
        raise InputError(f"damping must be in [0, 1), got {damping!r}")
    _positive("max_unbalanced", max_unbalanced, "-")
    _positive("stress_tol", stress_tol, "-")
    _positive("density", density, "kg/m³")
    if not isinstance(max_steps, (int, np.integer)) or max_steps <= 0:
        raise InputError(f"max_steps must be a positive integer, got {max_steps!r}")


def _place(radii, side, rng, max_tries=20000):
    """Random sequential placement of disks without overlap in a periodic square of ``side``, in
    the order given; None if a disk finds no room in ``max_tries`` draws."""
    n = len(radii)
    xy = np.zeros((n, 2))
    for k in range(n):
        for _ in range(max_tries):
            p = rng.uniform(0.0, side, 2)
            if k == 0:
                break
            d = xy[:k] - p
            d -= side * np.round(d / side)
            if np.all(np.einsum("ij,ij->i", d, d) > (radii[:k] + radii[k]) ** 2):
                break
        else:
            return None
        xy[k] = p
    return xy


def _check_final_size(loose, dense_void_ratio=0.12):
    """Refuse cells that YADE's periodic collider could not hold once packed."""
    from .yadeio import min_cell_height

    side = math.sqrt(math.pi * float(np.sum(loose.radii**2)) * (1.0 + dense_void_ratio))
    need = min_cell_height(loose.radii)
    if side < need:
        raise InputError(
            f"{loose.n_grains} grains of diameters up to {2 * loose.radii.max():.3g} m make a packed "
            f"cell about {side:.3g} m wide, less than the {need:.3g} m YADE's periodic collider "
            "needs (2.1 largest diameters): use more grains or a narrower diameter range"
        )


def initial_cell(n, dmin, dmax, seed, material, phi0=0.45):
    """The loose starting cell: ``n`` disks, diameters uniform in ``[dmin, dmax]``, no overlap,
    solid fraction ``phi0`` in a square periodic cell (grains in the order drawn).

    The disks are placed in the order drawn; where that leaves a late large disk no room (about
    2 % of 50-grain seeds at phi0 = 0.45), they are placed again from the same generator
    largest first, which fills the square more evenly (each disk keeps its drawn radius)."""
    rng = np.random.default_rng(seed)
    radii = 0.5 * rng.uniform(dmin, dmax, n)
    side = math.sqrt(math.pi * float(np.sum(radii**2)) / phi0)
    xy = _place(radii, side, rng)
    if xy is None:
        order = np.argsort(-radii, kind="stable")
        placed = _place(radii[order], side, rng)
        if placed is None:
            raise InputError(f"could not place {n} disks without overlap at the initial solid fraction "
                             f"phi0 = {phi0:g} (seed {seed}); lower phi0")
        xy = np.empty_like(placed)
        xy[order] = placed
    return Cell(hsize=np.eye(2) * side, centres=xy, radii=radii, material=material)


def pack_cell(n, dmin=0.3e-3, dmax=0.6e-3, seed=1, material=None, p0=0.2e6, *, phi0=0.45,
              packing_friction_deg=0.0, inertial_number=1e-3, damping=0.4, max_unbalanced=1e-3,
              stress_tol=1e-3, density=2650.0, chunk=50, max_steps=2_000_000):
    """Pack a random periodic cell isotropically to ``p0`` with YADE; return it as a :class:`Cell`.

    Parameters
    ----------
    n : int
        Number of disks (>= :data:`MIN_GRAINS`).
    dmin, dmax : float
        Diameter range [m]; diameters are uniform in it.
    seed : int
        Seed of NumPy's ``default_rng`` (diameters and positions).
    material : Material
        Contact law of the returned cell (default ``Material()``: the paper's springs, φ = 25°).
    p0 : float
        Isotropic confining stress [Pa], compression positive: the cell ends at
        ``σxx = σyy = -p0`` (2D stress per area × thickness).
    phi0 : float
        Solid fraction of the loose start.
    packing_friction_deg : float
        Contact friction during compaction [degrees] (0: frictionless, the densest packing).
    inertial_number : float
        Largest inertial number ``ε̇ d_mean sqrt(ρ/p0)`` of the compaction.
    damping : float
        Cundall's local damping during compaction.
    max_unbalanced, stress_tol : float
        Equilibrium tolerances: YADE's unbalanced force ratio, and ``|p_a - p0| / p0`` for a = x, y.
    density : float
        Grain density [kg/m³] (time scale only).
    chunk : int
        DEM steps between two servo updates.
    max_steps : int
        Give up (:class:`ConvergenceError`) after this many DEM steps.

    Returns
    -------
    Cell
        Contacts and forces at ``p0``; ``provenance`` holds every parameter, the seed, YADE's
        version, the DEM steps, time step, final unbalanced force and stress.

    Raises
    ------
    InputError
        On any invalid input (checked before YADE is touched).
    ConvergenceError
        If equilibrium at ``p0`` is not reached within ``max_steps``.
    """
    if material is None:
        material = Material()
    validate_pack_inputs(n, dmin, dmax, material, p0, phi0=phi0, packing_friction_deg=packing_friction_deg,
                         inertial_number=inertial_number, damping=damping, max_unbalanced=max_unbalanced,
                         stress_tol=stress_tol, density=density, max_steps=max_steps)
    if not isinstance(chunk, (int, np.integer)) or chunk < 1:
        raise InputError(f"chunk must be a positive integer, got {chunk!r}")
    from . import yadeio

    pack_material = Material(kn=material.kn, kt=material.kt, friction_deg=packing_friction_deg,
                             cohesion=0.0, thickness=material.thickness)
    loose = initial_cell(int(n), dmin, dmax, seed, pack_material, phi0)
    _check_final_size(loose)
    info = yadeio.scene_from_cell(loose, density=density, damping=damping)
    d_mean = 0.5 * (dmin + dmax)
    rate_max = inertial_number / (d_mean * math.sqrt(density / p0))
    steps, unbalanced = consolidate([-p0, -p0, 0.0], p0, rate_max, thickness=material.thickness,
                                    stress_tol=stress_tol, max_unbalanced=max_unbalanced, chunk=chunk,
                                    max_steps=max_steps)
    yw, yutils, mne = yadeio._yade()
    yadeio.refresh_forces(at_rest=True)
    unbalanced = float(yutils.unbalancedForce())  # of the returned state
    packed = wrap_into_cell(yadeio.cell_from_scene(material=material))
    if packing_friction_deg == 0:
        packed.contacts.ft[:] = 0.0  # frictionless: exactly (projection round-off otherwise)
    packed.strain = np.zeros(3)
    packed.rotations = np.zeros(packed.n_grains)
    if material.cohesion > 0:
        packed.contacts.bonded = structure.load_bearing(packed)
    s = structure.love_stress(packed)
    packed.provenance = {
        "generator": "yade_fe2.packing.pack_cell",
        "parameters": {
            "n": int(n), "dmin": dmin, "dmax": dmax, "seed": seed, "p0": p0, "phi0": phi0,
            "packing_friction_deg": packing_friction_deg, "inertial_number": inertial_number,
            "damping": damping, "max_unbalanced": max_unbalanced, "stress_tol": stress_tol,
            "density": density, "chunk": int(chunk), "max_steps": int(max_steps),
        },
        "material": {k: getattr(material, k) for k in ("kn", "kt", "friction_deg", "cohesion", "thickness")},
        "yade_version": yadeio.yade_version(),
        "yade_fe2_version": _version(),
        "dem_steps": int(steps), "dt": info["dt"], "unbalanced_force": float(unbalanced),
        "stress": [float(x) for x in s],
    }
    return packed


def consolidate(target, p_ref, rate_max, *, thickness, gain=None, stress_tol=1e-3, max_unbalanced=1e-3,
                chunk=50, max_steps=2_000_000, what="the packing"):
    """Servo the current YADE scene's cell to the 2D stress ``target`` and equilibrium.

    Every ``chunk`` steps the symmetric velocity gradient is set to
    ``ε̇_ab = clip(-g (σ_ab - target_ab)/p_ref, ±rate_max)`` (ab = xx, yy, xy; ``g = GAIN rate_max``
    unless given) until every ``|σ_ab - target_ab|/p_ref < stress_tol`` and YADE's unbalanced force
    ratio is below ``max_unbalanced``. Returns ``(steps, unbalanced)``; the velocity gradient is
    left at its last value (zero it before reading a state at rest).

    Raises
    ------
    ConvergenceError
        After ``max_steps`` steps without reaching the target.
    """
    from . import yadeio

    yw, yutils, mne = yadeio._yade()
    O = yw.Omega()
    target = np.asarray(target, float)
    gain = GAIN * rate_max if gain is None else gain
    steps = 0
    unbalanced = math.inf
    while True:
        s = yadeio.stress_from_scene(thickness)
        err = (s - target) / p_ref
        if np.all(np.abs(err) < stress_tol):
            unbalanced = float(yutils.unbalancedForce())
            if unbalanced < max_unbalanced:
                return steps, unbalanced
        if steps >= max_steps:
            raise ConvergenceError(
                f"{what} did not reach equilibrium at the stress {target.tolist()} Pa in {steps} DEM "
                f"steps (stress error {np.abs(err).max():.3g}, unbalanced force {unbalanced:.3g}); "
                "raise max_steps or loosen stress_tol / max_unbalanced",
                residual=float(unbalanced),
            )
        exx, eyy, exy = (float(x) for x in np.clip(-gain * err, -rate_max, rate_max))
        O.cell.velGrad = mne.Matrix3(exx, exy, 0, exy, eyy, 0, 0, 0, 0)
        yadeio.run_steps(chunk)
        steps += int(chunk)


#: Servo gain over the largest strain rate: ``g = GAIN ε̇_max`` (the rate saturates while the
#: stress error exceeds ``p0/GAIN``).
GAIN = 2.0


def wrap_into_cell(cell):
    """Move every centre into the cell (fractional coordinates in [0, 1)) by whole periods,
    adjusting the contact shifts so that every branch vector is unchanged; returns ``cell``."""
    frac = np.linalg.solve(cell.hsize, cell.centres.T).T
    k = np.floor(frac).astype(np.int64)
    cell.centres = cell.centres - k @ cell.hsize.T
    c = cell.contacts
    c.shift = c.shift + k[c.j] - k[c.i]
    return cell


def _version():
    from . import __version__

    return __version__

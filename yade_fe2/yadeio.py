"""Cells to YADE periodic scenes and back.

A :class:`~yade_fe2.cell.Cell` becomes a YADE periodic scene of spheres at ``z = 0`` (the disks)
whose motion is restricted to the plane (``blockedDOFs = 'zXY'``), with the disks' own mass
``ρ π r² t`` and inertia ``m r²/2``, in a periodic cell whose z-length exceeds the largest
diameter so that a sphere never touches its own z-images. The contact law is the cell's:

- cohesionless material (``cohesion == 0``): ``FrictMat`` +
  ``Ip2_FrictMat_FrictMat_FrictPhys`` with constant ``kn``, ``ks`` and friction angle given as
  MatchMakers + ``Law2_ScGeom_FrictPhys_CundallStrack`` (linear springs, Coulomb slider);
- cohesive material (``cohesion > 0``): ``CohFrictMat`` + ``Ip2_CohFrictMat_CohFrictMat_CohFrictPhys``
  + ``Law2_ScGeom6D_CohFrictPhys_CohesionMoment`` without rolling resistance. That Ip2 has no
  stiffness MatchMaker; every disk gets its own material with ``young = kn / r`` and
  ``poisson = kt / kn``, for which YADE's harmonic mean gives exactly ``kn`` and ``kt`` for any
  pair. Bonded contacts of the cell get ``normalAdhesion = shearAdhesion = c`` [N]. YADE's bond
  breaks when the tensile normal force exceeds ``c`` or when ``|Tt| > c - Tn tanφ`` (then slides
  at ``-Tn tanφ``); the paper's extra ``sqrt(Tn²+Tt²) <= c`` test is not applied by YADE.
  New contacts are never bonded (``c = 0`` for good once broken, as in the paper).

Units: forces are the same in both worlds [N]; YADE divides its stresses by the 3D cell volume
``area * z_size``, ours by ``area * thickness``, so :func:`stress_from_scene` rescales.

Contacts: the YADE interaction ``(id1, id2, cellDist)`` is the cell contact ``(i, j, shift)``
with ``i = id1``, ``j = id2``, ``shift = cellDist[:2]``; the force on ``id1`` is
``-(normalForce + shearForce)``, projected on our ``(n, t)`` frame.

.. warning::
   YADE's ``Omega`` is one per process. :func:`scene_from_cell`, :func:`export_scene` and
   :func:`import_scene` **reset its current scene** (whatever scene was loaded there is lost;
   other scenes, such as the private one of :mod:`yade_fe2.collider`, are kept: ``O.reset()``
   would delete them and leave the collider working in, and wiping, the current scene);
   :func:`cell_from_scene`
   and :func:`stress_from_scene` read the current scene. Use one OpenMP thread
   (``OMP_NUM_THREADS=1``, the default set by :func:`yade_fe2.yadeenv.import_yade`) for
   repeatable runs.
"""
from __future__ import annotations

import json
import math
import os
from dataclasses import asdict, fields

import numpy as np

from .cell import Cell, Contacts, Material
from .errors import CellFormatError, InputError
from .yadeenv import import_yade

__all__ = [
    "DENSITY", "TAG", "critical_timestep", "min_cell_height", "run_steps", "refresh_forces", "scene_from_cell", "cell_from_scene",
    "stress_from_scene", "export_scene", "import_scene", "yade_version",
]

#: Default grain density [kg/m³] (quartz); it only sets the time scale of dynamic DEM.
DENSITY = 2650.0
#: Key of ``O.tags`` holding our JSON metadata (material, strain, provenance, rotations).
TAG = "yade_fe2"
#: Safety factor of :func:`critical_timestep`.
DT_SAFETY = 0.5
_Z_FACTOR = 3.0  # z-length of the 3D cell / largest diameter
#: Collider's Verlet distance, relative to the smallest radius (YADE's negative convention).
VERLET = 0.05


def _yade():
    """The YADE modules we need: ``(yade.wrapper, yade.utils, minieigen)``."""
    import_yade()
    import yade.minieigenHP as mne
    import yade.utils as yutils
    import yade.wrapper as yw

    return yw, yutils, mne


def yade_version():
    """YADE's version string (e.g. ``'2023.02a'``)."""
    import_yade()
    import yade.config

    return str(yade.config.version)


def critical_timestep(cell, density=DENSITY, safety=DT_SAFETY):
    """A stable explicit time step for the cell's disks [s].

    The stiffest grain mode is the rotation of the lightest disk held by six contacts,
    ``ω² ≈ 6 (kn + 2 kt) / m_min``; the step is ``safety * 2/ω`` (central differences are stable
    for ``dt < 2/ω``), with ``m_min = ρ π r_min² t``.
    """
    m = cell.material
    m_min = density * math.pi * float(np.min(cell.radii)) ** 2 * m.thickness
    omega = math.sqrt(6.0 * (m.kn + 2.0 * m.kt) / m_min)
    return safety * 2.0 / omega


def z_size(cell):
    """z-length of the 3D periodic cell holding the disks [m]."""
    return _Z_FACTOR * 2.0 * float(np.max(cell.radii))


def min_cell_height(radii):
    """Smallest cell height YADE's periodic collider accepts for these radii [m]: twice the
    span of the largest bounding box (diameter + Verlet distance on both sides), plus 2 %."""
    span = 2.0 * float(np.max(radii)) + 2.0 * VERLET * float(np.min(radii))
    return 2.04 * span


def _check_cell_size(cell):
    h = cell.hsize
    heights = [cell.area / np.linalg.norm(h[:, k]) for k in (0, 1)]
    need = min_cell_height(cell.radii)
    if min(heights) < need:
        raise InputError(
            f"the cell is too small for YADE's periodic collider: its heights {heights[0]:.4g} m, "
            f"{heights[1]:.4g} m must be at least {need:.4g} m (about 2.1 largest diameters); "
            "use more grains or a larger cell"
        )


def _tags_meta(cell):
    return {
        "format": "yade-fe2-scene",
        "version": 1,
        "material": asdict(cell.material),
        "strain": [float(x) for x in cell.strain],
        "rotations": [float(x) for x in cell.rotations],
        "provenance": cell.provenance,
    }


def scene_from_cell(cell, *, density=DENSITY, damping=0.2, dt=None):
    """Reset YADE's ``Omega`` and build the periodic scene of ``cell``.

    The scene holds one sphere per grain (body id = grain index), the contact law of the cell's
    material, the engines ``ForceResetter, InsertionSortCollider (label 'collider'),
    InteractionLoop (label 'loop'), NewtonIntegrator (label 'newton')``, and the cell's contacts
    with their forces ``fn``, ``ft``. YADE creates interactions only between overlapping disks:
    listed contacts whose disks do not overlap are dropped (counted in ``missing``), overlapping
    pairs that the cell did not list get YADE's ``kn × overlap`` and no shear force (counted in
    ``extra``). The scene has made one step with the integrator switched off (grains did not
    move); ``O.iter`` is 1.

    Parameters
    ----------
    cell : Cell
    density : float
        Grain density [kg/m³]; disk mass ``ρ π r² t``.
    damping : float
        Cundall's non-viscous damping of ``NewtonIntegrator`` (0 <= damping < 1).
    dt : float, optional
        Time step [s]; default :func:`critical_timestep`.

    Returns
    -------
    dict
        ``dt``, ``z_size``, ``missing``, ``extra`` (contact counts), ``n_interactions``.

    Raises
    ------
    InputError
        If the cell is smaller than 2.2 largest diameters across, or a parameter is invalid.
    """
    if not (np.isfinite(density) and density > 0):
        raise InputError(f"density must be a positive number [kg/m³], got {density!r}")
    if not (0.0 <= damping < 1.0):
        raise InputError(f"damping must be in [0, 1), got {damping!r}")
    if cell.n_grains == 0:
        raise InputError("the cell has no grains")
    _check_cell_size(cell)
    if dt is None:
        dt = critical_timestep(cell, density)
    if not (np.isfinite(dt) and dt > 0):
        raise InputError(f"time step must be a positive number [s], got {dt!r}")
    yw, yutils, mne = _yade()
    O = yw.Omega()
    O.resetThisScene()  # not O.reset(): keep the collider's scene
    mat = cell.material
    lz = z_size(cell)
    O.periodic = True
    h = cell.hsize
    O.cell.hSize = mne.Matrix3(h[0, 0], h[0, 1], 0.0, h[1, 0], h[1, 1], 0.0, 0.0, 0.0, lz)
    cohesive = mat.cohesion > 0
    phi = math.radians(mat.friction_deg)
    if not cohesive:
        O.materials.append(yw.FrictMat(young=1.0, poisson=1.0, frictionAngle=phi, density=density, label="grains"))
    bodies = []
    for k in range(cell.n_grains):
        r = float(cell.radii[k])
        if cohesive:
            # one material per disk: harmonic mean of young*r gives kn for any pair
            mid = O.materials.append(yw.CohFrictMat(
                young=mat.kn / r, poisson=mat.kt / mat.kn, frictionAngle=phi, density=density,
                isCohesive=True, momentRotationLaw=False, normalCohesion=0.0, shearCohesion=0.0,
                fragile=True,
            ))
        else:
            mid = 0
        b = yutils.sphere((float(cell.centres[k, 0]), float(cell.centres[k, 1]), 0.0), r,
                          material=mid, color=(0.6, 0.6, 0.6))
        mass = density * math.pi * r * r * mat.thickness
        inertia = 0.5 * mass * r * r
        b.state.mass = mass
        b.state.inertia = (inertia, inertia, inertia)
        b.state.blockedDOFs = "zXY"
        b.state.ori = mne.Quaternion(mne.Vector3(0, 0, 1), float(cell.rotations[k]))
        bodies.append(b)
    O.bodies.append(bodies)
    if cohesive:
        loop = yw.InteractionLoop(
            [yw.Ig2_Sphere_Sphere_ScGeom6D()],
            [yw.Ip2_CohFrictMat_CohFrictMat_CohFrictPhys(setCohesionNow=False, setCohesionOnNewContacts=False)],
            [yw.Law2_ScGeom6D_CohFrictPhys_CohesionMoment(always_use_moment_law=False)],
            label="loop",
        )
    else:
        loop = yw.InteractionLoop(
            [yw.Ig2_Sphere_Sphere_ScGeom()],
            [yw.Ip2_FrictMat_FrictMat_FrictPhys(
                kn=yw.MatchMaker(algo="val", val=mat.kn), ks=yw.MatchMaker(algo="val", val=mat.kt),
                frictAngle=yw.MatchMaker(algo="val", val=phi),
            )],
            [yw.Law2_ScGeom_FrictPhys_CundallStrack()],
            label="loop",
        )
    O.engines = [
        yw.ForceResetter(),
        yw.InsertionSortCollider([yw.Bo1_Sphere_Aabb()], verletDist=-VERLET, label="collider"),
        loop,
        yw.NewtonIntegrator(damping=damping, gravity=(0, 0, 0), label="newton"),
    ]
    O.dt = dt
    O.tags[TAG] = json.dumps(dict(_tags_meta(cell), density=density))
    # one step without the integrator: the collider and the contact law create the interactions
    newton = O.engines[-1]
    newton.dead = True
    O.step()
    newton.dead = False
    stored = {}
    c = cell.contacts
    for k in range(len(c)):
        i, j, s = int(c.i[k]), int(c.j[k]), (int(c.shift[k, 0]), int(c.shift[k, 1]))
        if i > j:  # YADE keeps id1 < id2; the swapped contact has the same (fn, ft)
            i, j, s = j, i, (-s[0], -s[1])
        stored[(i, j, s)] = k
    found = set()
    extra = 0
    for inter in O.interactions:
        if not inter.isReal:
            continue
        i, j = inter.id1, inter.id2
        cd = inter.cellDist
        s = (int(cd[0]), int(cd[1]))
        k = stored.get((i, j, s))
        if k is None:
            extra += 1
            continue
        found.add(k)
        l = cell.centres[j] + h @ np.array(s, float) - cell.centres[i]
        n = l / np.linalg.norm(l)
        t = np.array([-n[1], n[0]])
        fnv = -c.fn[k] * n  # YADE: the force on id1 is -(normalForce + shearForce)
        ftv = -c.ft[k] * t
        inter.phys.normalForce = mne.Vector3(float(fnv[0]), float(fnv[1]), 0.0)
        inter.phys.shearForce = mne.Vector3(float(ftv[0]), float(ftv[1]), 0.0)
        if cohesive and bool(c.bonded[k]):
            inter.phys.normalAdhesion = mat.cohesion
            inter.phys.shearAdhesion = mat.cohesion
            inter.phys.cohesionBroken = False
            inter.phys.initCohesion = False
    return {
        "dt": float(dt), "z_size": lz, "missing": len(c) - len(found), "extra": extra,
        "n_interactions": sum(1 for i in O.interactions if i.isReal),
    }


def _rotation_angles(zw):
    """Counter-clockwise rotations [rad] about z of quaternions given by their (z, w)
    components (rows), in (-π, π]."""
    q = np.asarray(zw, float).reshape(-1, 2)
    z, w = q[:, 0], q[:, 1]
    sign = np.where(w >= 0, 1.0, -1.0)
    return 2.0 * np.arctan2(sign * z, sign * w)


def _interaction_record(x, index):
    """Grain indices, cell shift, normal and shear force (xy) and bonded flag of a YADE
    interaction, as one tuple (for a vectorized reading of all of them)."""
    cd, ph = x.cellDist, x.phys
    nf, sf = ph.normalForce, ph.shearForce
    return (index[x.id1], index[x.id2], cd[0], cd[1], nf[0], nf[1], sf[0], sf[1],
            not getattr(ph, "cohesionBroken", True))


def _wrap(a):
    return np.remainder(a + math.pi, 2.0 * math.pi) - math.pi


def cell_from_scene(*, material=None, provenance=None):
    """Read the current YADE scene as a :class:`Cell` (reads, does not reset, ``Omega``).

    Grains are the sphere bodies in id order; hsize is the xy block of ``O.cell.hSize``.
    Material, strain and provenance come from ``O.tags['yade_fe2']`` when the scene was made by
    :func:`scene_from_cell` (strain then adds the deformation ``sym(trsf - I)`` applied since);
    otherwise the stiffnesses and friction are those of the interactions (all equal, else the
    first one's), cohesion 0 and thickness 1 mm unless ``material`` is given. Rotations are
    unwrapped against the stored ones (exact if no grain turned by more than π since).

    Raises
    ------
    InputError
        If the scene is not periodic, has non-sphere bodies, or is not a plane of disks.
    """
    yw, yutils, mne = _yade()
    O = yw.Omega()
    if not O.periodic:
        raise InputError("the YADE scene is not periodic (O.periodic is False); a unit cell needs periodic boundaries")
    bodies = [b for b in O.bodies if b is not None]
    if not bodies:
        raise InputError("the YADE scene has no bodies")
    if any(type(b.shape).__name__ != "Sphere" for b in bodies):
        kinds = sorted({type(b.shape).__name__ for b in bodies})
        raise InputError(f"the YADE scene holds {kinds} bodies; a cell can only be read from spheres (disks)")
    ids = [b.id for b in bodies]
    index = {bid: k for k, bid in enumerate(ids)}
    pos = np.array([[b.state.pos[0], b.state.pos[1], b.state.pos[2]] for b in bodies])
    radii = np.array([b.shape.radius for b in bodies], float)
    if np.ptp(pos[:, 2]) > 1e-6 * float(np.min(radii)):
        raise InputError(
            "the spheres of the YADE scene are not in one plane z = const; a 2D cell needs disks "
            "(spheres at equal z with blockedDOFs 'zXY')"
        )
    H = O.cell.hSize
    hsize = np.array([[H[0, 0], H[0, 1]], [H[1, 0], H[1, 1]]], float)
    if max(abs(H[0, 2]), abs(H[1, 2]), abs(H[2, 0]), abs(H[2, 1])) > 1e-12 * abs(H[2, 2]):
        raise InputError("the YADE cell is not a prism along z (hSize couples z with x or y)")
    meta = None
    if TAG in O.tags.keys():
        try:
            meta = json.loads(O.tags[TAG])
        except ValueError as exc:
            raise CellFormatError(f"O.tags[{TAG!r}] is not valid JSON: {exc}") from exc
    # (minieigen quaternions are read by index: iterating one costs about ten times as much)
    rotations = _rotation_angles([(q[2], q[3]) for q in (b.state.ori for b in bodies)])
    if meta is not None and len(meta.get("rotations", [])) == len(bodies):
        ref = np.array(meta["rotations"], float)
        rotations = ref + _wrap(rotations - ref)
    inters = [i for i in O.interactions if i.isReal]
    if material is None:
        if meta is not None:
            known = {f.name for f in fields(Material)}
            material = Material(**{k: v for k, v in meta["material"].items() if k in known})
        elif inters:
            p = inters[0].phys
            material = Material(kn=float(p.kn), kt=float(p.ks),
                                friction_deg=math.degrees(math.atan(float(p.tangensOfFrictionAngle))),
                                cohesion=float(getattr(p, "normalAdhesion", 0.0)))
        else:
            material = Material()
    # One pass over YADE's interactions for the raw values, the geometry vectorized.
    raw = np.array([_interaction_record(x, index) for x in inters], float).reshape(-1, 9)
    m = len(raw)
    ci, cj = raw[:, 0].astype(np.int64), raw[:, 1].astype(np.int64)
    shift = raw[:, 2:4].astype(np.int64)
    f = -(raw[:, 4:6] + raw[:, 6:8])
    bonded = raw[:, 8] != 0.0
    xy = pos[:, :2]
    l = xy[cj] + shift @ hsize.T - xy[ci]
    n = l / np.linalg.norm(l, axis=1)[:, None]
    fn = np.einsum("ij,ij->i", f, n)
    ft = f[:, 1] * n[:, 0] - f[:, 0] * n[:, 1]
    strain = np.zeros(3)
    prov = {}
    if meta is not None:
        strain = np.array(meta.get("strain", [0, 0, 0]), float)
        prov = dict(meta.get("provenance", {}))
        F = O.cell.trsf
        strain = strain + np.array([F[0, 0] - 1.0, F[1, 1] - 1.0, F[0, 1] + F[1, 0]])
    prov.update(provenance or {})
    return Cell(hsize=hsize, centres=xy, radii=radii, rotations=rotations, material=material,
                contacts=Contacts(ci, cj, shift, fn, ft, bonded), strain=strain, provenance=prov)


def run_steps(n):
    """Advance the current scene by ``n`` DEM steps.

    ``O.run(n, True)`` costs about 40 ms of thread hand-over per call in YADE 2023.02a; a loop
    of ``O.step()`` costs ~2 µs a step, so short runs between servo updates use this.
    """
    yw, _, _ = _yade()
    step = yw.Omega().step
    for _ in range(int(n)):
        step()


def refresh_forces(at_rest=True):
    """Recompute the contact forces at the current positions without moving the grains.

    After ``O.step()`` the grains have moved past the positions the forces were computed at;
    this makes one step with ``NewtonIntegrator`` switched off (and, with ``at_rest``, the grain
    velocities and the cell's velocity gradient zeroed first, so that no shear increment is
    added) so that forces and positions belong to the same state.
    """
    yw, _, mne = _yade()
    O = yw.Omega()
    if at_rest:
        O.cell.velGrad = mne.Matrix3.Zero
        for b in O.bodies:
            if b is not None:
                b.state.vel = mne.Vector3.Zero
                b.state.angVel = mne.Vector3.Zero
    newton = [e for e in O.engines if type(e).__name__ == "NewtonIntegrator"]
    for e in newton:
        e.dead = True
    O.step()
    for e in newton:
        e.dead = False


def stress_from_scene(thickness):
    """Our 2D stress ``(sxx, syy, sxy)`` [Pa] of the current scene: YADE's Love–Weber sum over
    ``area * thickness`` (symmetric part)."""
    yw, yutils, mne = _yade()
    O = yw.Omega()
    H = O.cell.hSize
    area = abs(H[0, 0] * H[1, 1] - H[0, 1] * H[1, 0])
    s = yutils.getStress(area * thickness)
    return np.array([s[0, 0], s[1, 1], 0.5 * (s[0, 1] + s[1, 0])])


def export_scene(cell, path, *, density=DENSITY, damping=0.2, dt=None):
    """Write ``cell`` as a YADE scene file that ``O.load(path)`` opens and ``O.run`` runs.

    Resets ``Omega`` (see :func:`scene_from_cell`, whose report is returned with ``path``).
    ``path`` should end with ``.yade.gz`` (also ``.yade``, ``.xml``, ``.xml.gz``, ``.xml.bz2``).
    """
    info = scene_from_cell(cell, density=density, damping=damping, dt=dt)
    yw, _, _ = _yade()
    d = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(d):
        raise InputError(f"cannot write {path!r}: folder {d!r} does not exist")
    yw.Omega().save(str(path), True)
    return dict(info, path=str(path))


def import_scene(path, *, material=None):
    """Reset ``Omega``, load the YADE scene file ``path`` and return it as a :class:`Cell`.

    Raises
    ------
    CellFormatError
        If the file is missing or YADE cannot read it.
    InputError
        If the scene is not a periodic plane of disks (see :func:`cell_from_scene`).
    """
    if not os.path.isfile(path):
        raise CellFormatError(f"YADE scene file {path!r} does not exist")
    yw, _, _ = _yade()
    O = yw.Omega()
    O.resetThisScene()  # not O.reset(): keep the collider's scene
    try:
        O.load(str(path), True)
    except RuntimeError as exc:
        raise CellFormatError(
            f"YADE cannot read {path!r} ({exc}); it must be a scene saved by O.save() with this "
            f"YADE ({yade_version()})"
        ) from exc
    return cell_from_scene(material=material, provenance={"imported_from": os.path.abspath(path), "yade_iter": int(O.iter)})

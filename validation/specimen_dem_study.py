"""FE² against a pure YADE DEM biaxial specimen (issue 5, study 6).

DEM side: a plane specimen of disks (same diameters 0.3–0.6 mm uniform, same contact law as the
GEM cells: linear kn = 5e4 N/m, kt = 3.5e4 N/m, Coulomb φ = 25°, thickness 1 mm, disks = spheres
at z = 0 with blocked DOFs 'zXY', mass ρπr²t, as :mod:`yade_fe2.yadeio` builds the cells), aspect
1:2, in YADE's dynamic DEM (Cundall–Strack, local damping 0.2):

1. a loose jittered lattice is compacted *frictionless* by four servo-controlled walls to an
   isotropic 0.2 MPa (as :func:`yade_fe2.packing.pack_cell` packs the cells, frictionless, so the
   void ratio lands near the cells' ≈ 0.17); the grains are also moved affinely with the box
   every servo update (as the periodic cell's homoDeform does), else the walls sweep the loose
   grains into dense layers along them and the packing jams anisotropically; it stops at
   |σ/σ3 − 1| < 0.5 % on both axes and YADE's unbalanced force ratio < 5e-3 (tighter takes a
   5000-disk frictionless box very long: collapse events);
2. friction φ = 25° is switched on for every grain contact; the side walls are removed and
   replaced by a **flexible membrane**: the sides are cut into bins of one mean diameter in height
   and the outermost free grain of each bin gets a horizontal dead force ``σ3 t H/n_bins`` (the
   FE² side load is a dead pressure with reference normals, i.e. horizontal: the same), updated
   every ``--membrane-every`` steps;
3. **rough platens**: the grains touching the top and bottom walls are glued to them (all DOFs
   blocked, moved with the platen); the platen walls keep friction tan φ_w = 1 for any grain that
   reaches them later; the top platen moves down at a constant engineering rate of inertial
   number ``I = ε̇ d_mean sqrt(ρ/σ3)`` (default 5e-5; 1e-4 and 2e-4 runs show the rate effect),
   ramped up over the first 2000 steps.

Recorded (``dem_curve.csv``): ε_y = ΔH/H0, σ_y = P/L0 (P: force on a platen and its glued
grains, L0 the initial width, the wall gap at the end of the consolidation, as FE²; σ_y is the
mean of the top and the bottom platen, both in the CSV: local damping acts against the grains'
absolute velocity, a body force against the downward motion, so the moving top one reads more), q = σ_y − σ3, ε_v = 1 − V/V0 with V the area inside the
membrane grains (bins), coordination, unbalanced force, inertial number. Grain positions at
every record (``work/.../positions.npz``) give the strain field: on a grid of spacing 2 d_mean,
a least-squares affine fit of the grain displacements within 2.5 d_mean, and
``γ_max = sqrt((ε_xx − ε_yy)² + γ_xy²)`` (FE²'s definition). The band angle is the inclination
(to the horizontal, i.e. the σ3 direction) of the straight line of largest mean γ_max (a Radon
transform of the field), found in (0°, 90°) and (90°, 180°) separately (the two arms of an X).

FE² side: the FE² run of ``validation/fe2_biaxial_study.py`` at σ3 = 0.2 MPa (5 cm × 10 cm,
rough platens, 2 × 4 Q4, one 100-grain cell, φ = 25°, 5 % in 20 steps) is reused from
``validation/work/`` if it is there (else it is run, ≈ 2 min); the 50-grain one is shown too if
present, the 4 × 8 and 8 × 16 ones of ``validation/mesh_study.py`` (50-grain cells), and the
4 × 8 one with 200-grain cells (the paper's cell size; ``fe2_biaxial_study.py --mesh 4x8
--grains 200 --steps 20``). Their band angles are measured with the same Radon transform on
their Gauss points (32, 128 or 512: coarse). The
element tests of single cells (``particle_count_study``, ``gem_vs_dem``) are quoted beside.

Outputs in ``validation/results/specimen_dem[_quick]/``: ``table.md`` / ``table.json``,
``dem_curve.csv``, ``curves.png`` (DEM and FE² overlaid), ``dem_gamma.png`` (DEM strain fields,
total and post-peak increment); the final YADE scene goes to the cache,
``validation/work/specimen_dem_<N>_s<seed>_I<I>_<strain>/specimen_end.yade.gz`` (2 MB).

    /usr/bin/python3 validation/specimen_dem_study.py [--quick] [--grains N] [--inertial-number I]

Runs at other rates or seeds (``--inertial-number``, ``--seed``) write to
``specimen_dem_<N>g_I<I>_s<seed>_<strain>/`` and are listed in the main run's table and curves
when their work folders are there (the main run is then redone from its cache, post-processing only).

Resumable: the consolidated scene and checkpoints of the test (every 0.5 % of axial strain) are
kept under ``validation/work/specimen_dem_<N>_<I>/``; a rerun continues from the last one.
"""
import argparse
import csv
import json
import math
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import _common as C  # noqa: E402

import numpy as np  # noqa: E402

KN, KT, PHI, THICK, RHO = 5.0e4, 3.5e4, 25.0, 1.0e-3, 2650.0
DMIN, DMAX = 0.3e-3, 0.6e-3
SIGMA3 = 2.0e5
PLATEN_TAN = 1.0
DAMPING = 0.2
COLUMNS = ["step", "eyy", "syy", "syy_top", "syy_bottom", "q", "stress_ratio", "ev", "exx", "width", "height",
           "coordination", "unbalanced", "inertial_number", "dem_steps", "wall_time"]
FE2_DIRS = {  # existing FE² runs of fe2_biaxial_study.py at σ3 = 0.2 MPa, φ = 25°, rough platens
    "FE² 2x4 Q4, 100-grain cells": ["fe2_biaxial_2x4_100g_phi25_2x4_100_0.05_20", "fe2_biaxial_2x4_100_0.05_20"],
    "FE² 2x4 Q4, 50-grain cells": ["fe2_biaxial_2x4_50g_phi25_2x4_50_0.04_16"],
    "FE² 4x8 Q4, 50-grain cells": ["mesh_study_50_0.04_16/4x8"],  # validation/mesh_study.py
    "FE² 4x8 Q4, 200-grain cells": ["fe2_biaxial_4x8_200g_phi25_4x8_200_0.05_20"],  # the paper's cell size
    "FE² 8x16 Q4, 50-grain cells": ["mesh_study_50_0.04_16/8x16"],  # mesh_study.py --meshes ...,8x16
}


def yade():
    from yade_fe2.yadeenv import import_yade

    import_yade()
    import yade.minieigenHP as mne
    import yade.utils as yu
    import yade.wrapper as yw

    return yw, yu, mne


def timestep():
    m_min = RHO * math.pi * (DMIN / 2) ** 2 * THICK
    return 0.5 * 2.0 / math.sqrt(6.0 * (KN + 2.0 * KT) / m_min)


class Scene:
    """Ids and helpers of the specimen scene (walls: left, right, bottom, top)."""

    def __init__(self, O):
        self.O = O
        meta = json.loads(O.tags["specimen"])
        self.walls = meta["walls"]
        self.grains = np.array(meta["grains"], int)
        self.glued_top = np.array(meta.get("glued_top", []), int)
        self.glued_bottom = np.array(meta.get("glued_bottom", []), int)

    def save_meta(self, **extra):
        meta = json.loads(self.O.tags["specimen"])
        meta.update(extra)
        self.O.tags["specimen"] = json.dumps(meta)

    def positions(self, ids=None):
        B = self.O.bodies
        ids = self.grains if ids is None else ids
        return np.array([[B[int(i)].state.pos[0], B[int(i)].state.pos[1]] for i in ids])

    def radii(self):
        return np.array([self.O.bodies[int(i)].shape.radius for i in self.grains])

    def wall_pos(self, name):
        w = self.walls[name]
        ax = 0 if name in ("left", "right") else 1
        return float(self.O.bodies[w].state.pos[ax])


def build(n_target, seed, O, yw, yu, mne):
    """Loose jittered lattice of about ``n_target`` disks (aspect 1:2) in four walls."""
    rng = np.random.default_rng(seed)
    nx = max(4, int(round(math.sqrt(n_target / 2))))
    ny = 2 * nx
    s = 1.15 * DMAX
    O.resetThisScene()
    O.periodic = False
    phi = 0.0  # frictionless compaction
    O.materials.append(yw.FrictMat(young=1.0, poisson=1.0, frictionAngle=phi, density=RHO, label="grains"))
    O.materials.append(yw.FrictMat(young=1.0, poisson=1.0, frictionAngle=0.0, density=RHO, label="sides"))
    O.materials.append(yw.FrictMat(young=1.0, poisson=1.0, frictionAngle=0.0, density=RHO, label="platens"))
    W, H = nx * s, ny * s
    walls = {
        "left": O.bodies.append(yu.wall(0.0, axis=0, sense=1, material=1)),
        "right": O.bodies.append(yu.wall(W, axis=0, sense=-1, material=1)),
        "bottom": O.bodies.append(yu.wall(0.0, axis=1, sense=1, material=2)),
        "top": O.bodies.append(yu.wall(H, axis=1, sense=-1, material=2)),
    }
    bodies = []
    for i in range(nx):
        for j in range(ny):
            d = rng.uniform(DMIN, DMAX)
            r = d / 2
            room = (s - d) / 2
            x = (i + 0.5) * s + rng.uniform(-room, room)
            y = (j + 0.5) * s + rng.uniform(-room, room)
            b = yu.sphere((x, y, 0.0), r, material=0, color=(0.6, 0.6, 0.6))
            mass = RHO * math.pi * r * r * THICK
            b.state.mass = mass
            b.state.inertia = (0.5 * mass * r * r,) * 3
            b.state.blockedDOFs = "zXY"
            bodies.append(b)
    ids = O.bodies.append(bodies)
    O.engines = [
        yw.ForceResetter(),
        yw.InsertionSortCollider([yw.Bo1_Sphere_Aabb(), yw.Bo1_Wall_Aabb()], verletDist=-0.05, label="collider"),
        yw.InteractionLoop(
            [yw.Ig2_Sphere_Sphere_ScGeom(), yw.Ig2_Wall_Sphere_ScGeom()],
            [yw.Ip2_FrictMat_FrictMat_FrictPhys(
                kn=yw.MatchMaker(algo="val", val=KN), ks=yw.MatchMaker(algo="val", val=KT),
                frictAngle=yw.MatchMaker(algo="val", val=0.0), label="ip2")],
            [yw.Law2_ScGeom_FrictPhys_CundallStrack()], label="loop"),
        yw.NewtonIntegrator(damping=0.4, gravity=(0, 0, 0), label="newton"),
    ]
    O.dt = timestep()
    O.tags["specimen"] = json.dumps({"walls": walls, "grains": list(ids), "seed": seed, "nx": nx, "ny": ny})
    return Scene(O)


def wall_stresses(sc):
    """σ_x, σ_y [Pa, compression positive] on the walls (mean of the two of each pair)."""
    O = sc.O
    w = sc.walls
    W = sc.wall_pos("right") - sc.wall_pos("left")
    H = sc.wall_pos("top") - sc.wall_pos("bottom")
    fx = 0.5 * (O.forces.f(w["right"])[0] - O.forces.f(w["left"])[0])  # grains push the walls outwards
    fy = 0.5 * (O.forces.f(w["top"])[1] - O.forces.f(w["bottom"])[1])
    return fx / (H * THICK), fy / (W * THICK), W, H


def consolidate(sc, yu, mne, imax=1e-3, tol=5e-3, max_unb=5e-3, chunk=50, max_steps=3_000_000):
    """Servo the four walls to the isotropic σ3 and static equilibrium."""
    O = sc.O
    d_mean = 0.5 * (DMIN + DMAX)
    base_rate = imax / (d_mean * math.sqrt(RHO / SIGMA3))
    steps = 0
    t0 = time.perf_counter()
    while True:
        sx, sy, W, H = wall_stresses(sc)
        ex, ey = sx / SIGMA3 - 1.0, sy / SIGMA3 - 1.0
        if abs(ex) < tol and abs(ey) < tol:
            unb = yu.unbalancedForce()
            if unb < max_unb:
                break
        if steps >= max_steps:
            raise RuntimeError(f"consolidation did not converge in {steps} steps (σx {sx:.4g}, σy {sy:.4g})")
        # inward strain rates (positive: the box shrinks): a common rate on the mean stress error
        # and a slower differential one on the difference, so that the box shrinks isotropically
        # (aspect kept) until the grains jam, and the anisotropy is corrected slowly after
        em, ed = 0.5 * (ex + ey), 0.5 * (ex - ey)
        fast = 5.0 if max(sx, sy) < 0.01 * SIGMA3 else 1.0  # a loose gas, moved affinely: no hurry
        rate_max = base_rate * fast
        common = float(np.clip(-2.0 * em, -1, 1)) * rate_max
        diff = float(np.clip(-2.0 * ed, -0.25, 0.25)) * rate_max if max(sx, sy) > 0.05 * SIGMA3 else 0.0
        rx, ry = common + diff, common - diff
        # affine part: the grains follow the box (as YADE's periodic cell moves them, homoDeform),
        # or the walls would sweep a loose assembly into dense layers along them
        x0, y0 = sc.wall_pos("left") + 0.5 * W, sc.wall_pos("bottom") + 0.5 * H
        h = chunk * O.dt
        for i in sc.grains:
            st = O.bodies[int(i)].state
            p = st.pos
            st.pos = mne.Vector3(p[0] - rx * h * (p[0] - x0), p[1] - ry * h * (p[1] - y0), 0.0)
        O.bodies[sc.walls["left"]].state.vel = mne.Vector3(0.5 * rx * W, 0, 0)
        O.bodies[sc.walls["right"]].state.vel = mne.Vector3(-0.5 * rx * W, 0, 0)
        O.bodies[sc.walls["bottom"]].state.vel = mne.Vector3(0, 0.5 * ry * H, 0)
        O.bodies[sc.walls["top"]].state.vel = mne.Vector3(0, -0.5 * ry * H, 0)
        O.run(chunk, True)
        steps += chunk
        if steps % 5000 == 0:
            C.log(f"  consolidation: {steps} steps, σx {sx / 1e6:.4f} σy {sy / 1e6:.4f} MPa, W {W * 1e3:.2f} mm, "
                  f"H {H * 1e3:.2f} mm, unbalanced {yu.unbalancedForce():.3g}, {time.perf_counter() - t0:.0f} s")
    for w in sc.walls.values():
        O.bodies[w].state.vel = mne.Vector3(0, 0, 0)
    return steps


def grain_contacts(sc):
    """Real grain–grain interactions (ids) of the scene."""
    g = set(int(i) for i in sc.grains)
    return [(i.id1, i.id2) for i in sc.O.interactions if i.isReal and i.id1 in g and i.id2 in g]


def void_ratio_and_coordination(sc):
    pos = sc.positions()
    r = sc.radii()
    W = sc.wall_pos("right") - sc.wall_pos("left")
    H = sc.wall_pos("top") - sc.wall_pos("bottom")
    solid = float(np.sum(math.pi * r * r))
    ncont = len(grain_contacts(sc))
    return W * H / solid - 1.0, 2.0 * ncont / len(r)


def start_test(sc, yw, yu, mne):
    """Friction on, side walls -> membrane, platen grains glued."""
    O = sc.O
    phi = math.radians(PHI)
    ip2 = [e for e in O.engines if isinstance(e, yw.InteractionLoop)][0].physDispatcher.functors[0]
    ip2.frictAngle = yw.MatchMaker(matches=((0, 1, 0.0), (0, 2, math.atan(PLATEN_TAN))), algo="val", val=phi)
    for b in (sc.walls["left"], sc.walls["right"]):
        O.bodies.erase(b)
    grains = set(int(i) for i in sc.grains)
    tanphi = math.tan(phi)
    for i in O.interactions:
        if i.isReal:
            if i.id1 in grains and i.id2 in grains:
                i.phys.tangensOfFrictionAngle = tanphi
            else:
                i.phys.tangensOfFrictionAngle = PLATEN_TAN
    yb, yt = sc.wall_pos("bottom"), sc.wall_pos("top")
    pos = sc.positions()
    r = sc.radii()
    tol = 0.02 * DMIN
    bottom = sc.grains[pos[:, 1] - r < yb + tol]
    top = sc.grains[pos[:, 1] + r > yt - tol]
    for i in list(bottom) + list(top):
        b = O.bodies[int(i)]
        b.state.blockedDOFs = "xyzXYZ"
        b.state.vel = mne.Vector3(0, 0, 0)
        b.state.angVel = mne.Vector3(0, 0, 0)
    O.engines[-1].damping = DAMPING
    sc.save_meta(glued_top=[int(i) for i in top], glued_bottom=[int(i) for i in bottom],
                 walls={"bottom": sc.walls["bottom"], "top": sc.walls["top"]})
    sc.glued_top, sc.glued_bottom = np.array(top, int), np.array(bottom, int)
    sc.walls = {"bottom": sc.walls["bottom"], "top": sc.walls["top"]}


class Membrane:
    """Horizontal dead forces σ3 t H/n on the outermost free grain of each side bin."""

    def __init__(self, sc, mne):
        self.sc, self.mne = sc, mne
        glued = set(sc.glued_top.tolist()) | set(sc.glued_bottom.tolist())
        self.free = np.array([i for i in sc.grains if int(i) not in glued], int)
        self.r = np.array([sc.O.bodies[int(i)].shape.radius for i in self.free])
        self.active = set()
        self.width_profile = None

    def clear_all(self):
        z = self.mne.Vector3(0, 0, 0)
        for i in self.sc.grains:
            self.sc.O.forces.setPermF(int(i), z)
        self.active = set()

    def update(self):
        sc, mne = self.sc, self.mne
        yb, yt = sc.wall_pos("bottom"), sc.wall_pos("top")
        H = yt - yb
        nb = max(4, int(round(H / (0.5 * (DMIN + DMAX)))))
        pos = sc.positions(self.free)
        k = np.clip(((pos[:, 1] - yb) / H * nb).astype(int), 0, nb - 1)
        xl = pos[:, 0] - self.r
        xr = pos[:, 0] + self.r
        f = SIGMA3 * THICK * H / nb
        new = {}
        widths = np.full(nb, np.nan)
        order_l = np.lexsort((xl, k))  # by bin, then x - r ascending
        order_r = np.lexsort((-xr, k))
        first = np.searchsorted(k[order_l], np.arange(nb))
        present = np.bincount(k, minlength=nb) > 0
        for b in range(nb):
            if not present[b]:
                continue
            il = order_l[first[b]]
            ir = order_r[np.searchsorted(k[order_r], b)]
            new[int(self.free[il])] = new.get(int(self.free[il]), 0.0) + f
            new[int(self.free[ir])] = new.get(int(self.free[ir]), 0.0) - f
            widths[b] = xr[ir] - xl[il]
        z = mne.Vector3(0, 0, 0)
        for i in self.active - set(new):
            sc.O.forces.setPermF(i, z)
        for i, fx in new.items():
            sc.O.forces.setPermF(i, mne.Vector3(fx, 0, 0))
        self.active = set(new)
        self.width_profile = widths
        ok = np.isfinite(widths)
        return float(np.sum(widths[ok]) * H / nb * nb / max(ok.sum(), 1)), float(np.mean(widths[ok]))


def platen_force(sc):
    """Axial force [N] on the top and the bottom platen (with their glued grains), compression +."""
    O = sc.O
    ft = O.forces.f(sc.walls["top"])[1] + sum(O.forces.f(int(i))[1] for i in sc.glued_top)
    fb = O.forces.f(sc.walls["bottom"])[1] + sum(O.forces.f(int(i))[1] for i in sc.glued_bottom)
    return float(ft), float(-fb)


def set_platen_velocity(sc, mne, v):
    O = sc.O
    O.bodies[sc.walls["top"]].state.vel = mne.Vector3(0, -v, 0)
    for i in sc.glued_top:
        O.bodies[int(i)].state.vel = mne.Vector3(0, -v, 0)


def coordination(sc, membrane):
    free = set(membrane.free.tolist())
    n = 0
    for i in sc.O.interactions:
        if i.isReal and i.id1 in free and i.id2 in free:
            n += 2
    return n / len(free)


def run_dem(args, work):
    yw, yu, mne = yade()
    O = yw.Omega()
    os.makedirs(work, exist_ok=True)
    # the consolidated specimen depends on the grains and the seed only: shared by the runs at
    # other rates
    base = os.path.join(C.WORK, f"specimen_dem_{args.grains}_s{args.seed}")
    cons = base + "_consolidated.yade.gz"
    info_path = base + "_consolidated.json"
    t0 = time.perf_counter()
    if os.path.exists(cons):
        O.load(cons)
        sc = Scene(O)
        info = C.read_json(info_path)
        C.log(f"consolidated specimen read from {cons}")
    else:
        sc = build(args.grains, args.seed, O, yw, yu, mne)
        n = len(sc.grains)
        C.log(f"specimen of {n} disks: compacting frictionless to {SIGMA3 / 1e6:g} MPa ...")
        steps = consolidate(sc, yu, mne)
        e, z = void_ratio_and_coordination(sc)
        W = sc.wall_pos("right") - sc.wall_pos("left")
        H = sc.wall_pos("top") - sc.wall_pos("bottom")
        info = {"n_grains": n, "consolidation_steps": steps, "consolidation_wall_time": time.perf_counter() - t0,
                "width": W, "height": H, "void_ratio_box": e, "coordination": z, "dt": O.dt}
        C.log(f"  consolidated in {steps} steps, {info['consolidation_wall_time']:.0f} s: W {W * 1e3:.2f} mm, "
              f"H {H * 1e3:.2f} mm, e (box) {e:.4f}, z {z:.3f}")
        O.save(cons)
        C.write_json_atomic(info, info_path)

    ckpt = os.path.join(work, "test.yade.gz")
    state_path = os.path.join(work, "test_state.json")
    pos_path = os.path.join(work, "positions.npz")
    rows, snaps = [], []
    if os.path.exists(ckpt) and os.path.exists(state_path):
        O.load(ckpt)
        sc = Scene(O)
        st = C.read_json(state_path)
        rows = st["rows"]
        info = st["info"]
        z = np.load(pos_path)
        snaps = [z["p%04d" % k] for k in range(len(rows))]
        ref = z["ref"]
        C.log(f"resumed at ε_y = {100 * rows[-1]['eyy']:.3f} % ({len(rows)} records)")
        mem = Membrane(sc, mne)
        mem.clear_all()
    else:
        O.load(cons)
        sc = Scene(O)
        start_test(sc, yw, yu, mne)
        mem = Membrane(sc, mne)
        mem.update()
        # settle under the membrane with the platens fixed
        for _ in range(40):
            O.run(args.membrane_every, True)
            mem.update()
        info["settle_steps"] = 40 * args.membrane_every
        ref = sc.positions()
        info["H0"] = sc.wall_pos("top") - sc.wall_pos("bottom")
        V0, W0 = mem.update()
        info["V0"], info["W0"] = V0, W0
    H0, V0, W0 = info["H0"], info["V0"], info["W0"]
    radii = sc.radii()
    d_mean = 0.5 * (DMIN + DMAX)
    rate = args.inertial_number / (d_mean * math.sqrt(RHO / SIGMA3))
    v = rate * H0
    dt = O.dt
    ramp_steps = 2000
    every = args.membrane_every
    targets = np.round(np.arange(0, args.axial_strain + 1e-12, args.record_every), 10)
    k = len(rows)
    test_steps = rows[-1]["dem_steps"] if rows else 0
    t_start = time.perf_counter() - (rows[-1]["wall_time"] if rows else 0.0)
    next_ckpt = (rows[-1]["eyy"] if rows else 0.0) + args.checkpoint_every
    info.update({"strain_rate": rate, "platen_velocity": v, "inertial_number": args.inertial_number,
                 "membrane_every": every, "ramp_steps": ramp_steps})
    C.log(f"biaxial test: H0 {H0 * 1e3:.3f} mm, W0 {W0 * 1e3:.3f} mm, rate {rate:.4g} /s (I = {args.inertial_number:g}), "
          f"dt {dt:.3g} s, ≈ {args.axial_strain / (rate * dt):.0f} steps to {100 * args.axial_strain:g} %")
    mem.update()
    while k < len(targets):
        H = sc.wall_pos("top") - sc.wall_pos("bottom")
        eyy = (H0 - H) / H0
        if eyy >= targets[k] - 1e-12:
            V, W = mem.update()
            ft, fb = platen_force(sc)
            syy = ft / (W0 * THICK)
            row = {"step": k, "eyy": eyy, "syy": syy, "syy_bottom": fb / (W0 * THICK), "q": syy - SIGMA3,
                   "stress_ratio": syy / SIGMA3, "ev": 1.0 - V / V0, "exx": V / (V0 * (1.0 - eyy)) - 1.0,
                   "width": W, "height": H, "coordination": coordination(sc, mem),
                   "unbalanced": float(yu.unbalancedForce()), "inertial_number": args.inertial_number,
                   "dem_steps": test_steps, "wall_time": time.perf_counter() - t_start}
            rows.append(row)
            snaps.append(sc.positions().astype(np.float64))
            C.log(f"  ε_y {100 * eyy:6.3f} %: q {row['q'] / 1e6:.4f} MPa (bottom {(row['syy_bottom'] - SIGMA3) / 1e6:.4f}), "
                  f"ε_v {100 * row['ev']:+.3f} %, z {row['coordination']:.3f}, unb {row['unbalanced']:.3g}, "
                  f"{test_steps} steps, {row['wall_time']:.0f} s")
            k += 1
            if eyy >= next_ckpt - 1e-12 or k == len(targets):
                O.save(ckpt + ".tmp.yade.gz")
                os.replace(ckpt + ".tmp.yade.gz", ckpt)
                np.savez(pos_path + ".tmp.npz", ref=ref, radii=radii, **{"p%04d" % j: s for j, s in enumerate(snaps)})
                os.replace(pos_path + ".tmp.npz", pos_path)
                C.write_json_atomic({"rows": rows, "info": info}, state_path)
                next_ckpt += args.checkpoint_every
            if k == len(targets):
                break
        ramp = min(1.0, (test_steps + 0.5 * every) / ramp_steps)
        n = every
        remaining = (targets[k] - eyy) * H0 / max(ramp * v * dt, 1e-30)
        n = int(max(1, min(every, math.ceil(remaining - 1e-9))))
        set_platen_velocity(sc, mne, ramp * v)
        O.run(n, True)
        test_steps += n
        mem.update()
    set_platen_velocity(sc, mne, 0.0)
    info["test_steps"] = test_steps
    info["test_wall_time"] = rows[-1]["wall_time"]
    return rows, np.array(snaps), ref, radii, info, O


def interior_structure(path, margin=2 * DMAX):
    """Void ratio and coordination (2 × grain–grain contacts per grain, rattlers included: the
    cells' definition) of the consolidated specimen ``path``, inside the walls and away from them
    by ``margin`` (the wall layer is looser). Resets YADE's scene."""
    from scipy.spatial import cKDTree

    yw, yu, mne = yade()
    O = yw.Omega()
    O.load(path)
    sc = Scene(O)
    pos, r = sc.positions(), sc.radii()
    x0, x1 = sc.wall_pos("left") + margin, sc.wall_pos("right") - margin
    y0, y1 = sc.wall_pos("bottom") + margin, sc.wall_pos("top") - margin
    h = DMIN / 15
    X, Y = np.meshgrid(np.arange(x0, x1, h), np.arange(y0, y1, h))
    P = np.column_stack([X.ravel(), Y.ravel()])
    tree = cKDTree(pos)
    d, k = tree.query(P, k=4)
    inside = np.any(d < r[k], axis=1)
    phi = float(inside.mean())
    index = {int(g): j for j, g in enumerate(sc.grains)}
    count = np.zeros(len(r))
    for a, b in grain_contacts(sc):
        count[index[a]] += 1
        count[index[b]] += 1
    inner = (pos[:, 0] > x0) & (pos[:, 0] < x1) & (pos[:, 1] > y0) & (pos[:, 1] < y1)
    return {"void_ratio_interior": 1.0 / phi - 1.0, "coordination_interior": float(count[inner].mean()),
            "rattlers_interior": float(np.mean(count[inner] < 2)), "margin": margin}


def other_runs(args, work):
    """``{label: rows}`` of the other DEM runs of this specimen size in validation/work/ (other
    rates or seeds, same final strain), rescaled to σ_y = P/L0 like the main run."""
    import glob

    out = {}
    for d in sorted(glob.glob(os.path.join(C.WORK, f"specimen_dem_{args.grains}_s*_I*_{args.axial_strain:g}"))):
        if os.path.abspath(d) == os.path.abspath(work) or not os.path.exists(os.path.join(d, "test_state.json")):
            continue
        st = C.read_json(os.path.join(d, "test_state.json"))
        info, rows = st["info"], st["rows"]
        L0 = info["width"]
        for r in rows:
            top, bottom = r["syy"] * info["W0"] / L0, r["syy_bottom"] * info["W0"] / L0
            r["syy_top"], r["syy_bottom"], r["syy"] = top, bottom, 0.5 * (top + bottom)
            r["q"] = r["syy"] - SIGMA3
        name = os.path.basename(d)[len("specimen_dem_"):]
        seed = name.split("_")[1]
        label = f"DEM {seed.replace('s', 'seed ')}, I = {info['inertial_number']:g}"
        out[label] = {"rows": rows, "info": info, "complete": rows[-1]["eyy"] >= args.axial_strain - 1e-9}
    return out


def cell_reference_lines():
    """Peak stress ratios of single-cell element tests from earlier studies' results (if there)."""
    import glob

    out = []
    pc = C.read_json(os.path.join(C.RESULTS, "particle_count_study", "cells.json"))
    if pc:
        for n in (100, 50):
            cs = [c for c in pc["cells"] if c["N"] == n]
            s1 = [c["peak_ratio"] for c in cs if c["seed"] == 1]
            if cs:
                ratios = ", ".join(format(c["peak_ratio"], ".3f") for c in cs)
                seeds = ", ".join(str(c["seed"]) for c in cs)
                out.append(f"- {n}-grain GEM cells alone (particle_count_study, biaxial to {100 * cs[0]['end_axial']:g} %): "
                           f"largest σ1/σ3 {ratios} (seeds {seeds}; seed 1, the FE² cell: {s1[0]:.3f}, q = "
                           f"{(s1[0] - 1) * SIGMA3 / 1e6:.3f} MPa)")
    for kind, pat in (("GEM", "seed*_gem.csv"), ("DEM I = 1e-4", "seed*_dem_I0.0001.csv")):
        files = sorted(glob.glob(os.path.join(C.RESULTS, "gem_vs_dem", pat)))
        if files:
            peaks = []
            for fn in files:
                with open(fn) as f:
                    rows = list(csv.DictReader(f))
                R = np.array([float(r["stress_ratio"]) for r in rows])
                e = np.array([-float(r["eyy"]) for r in rows])
                k = int(np.argmax(R))
                peaks.append(f"{R[k]:.3f} at {100 * e[k]:.2f} %")
            out.append(f"- 200-grain cells alone, {kind} (gem_vs_dem, biaxial to 10 %, seeds 1–3): peak σ1/σ3 "
                       + "; ".join(peaks))
    if out:
        out = ["Element tests of single periodic cells at σ3 = 0.2 MPa (no specimen, no platens), for the peak:", ""] + out + [""]
    return out


def write_curve(rows, path):
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=COLUMNS)
        w.writeheader()
        for r in rows:
            w.writerow({c: r[c] for c in COLUMNS})


def strain_field(ref, cur, spacing, radius, box):
    """Affine least-squares fit of the displacements ``cur − ref`` around grid nodes of the
    reference box: returns the grid x, y and γ_max, ε_v (NaN where fewer than 6 grains)."""
    from scipy.spatial import cKDTree

    x0, x1, y0, y1 = box
    gx = np.arange(x0 + 0.5 * spacing, x1, spacing)
    gy = np.arange(y0 + 0.5 * spacing, y1, spacing)
    X, Y = np.meshgrid(gx, gy)
    tree = cKDTree(ref)
    u = cur - ref
    gam = np.full(X.shape, np.nan)
    ev = np.full(X.shape, np.nan)
    for idx in np.ndindex(X.shape):
        c = np.array([X[idx], Y[idx]])
        nb = tree.query_ball_point(c, radius)
        if len(nb) < 6:
            continue
        A = np.column_stack([np.ones(len(nb)), ref[nb] - c])
        sol, *_ = np.linalg.lstsq(A, u[nb], rcond=None)
        G = sol[1:].T  # G[a, b] = du_a/dx_b
        gam[idx] = math.hypot(G[0, 0] - G[1, 1], G[0, 1] + G[1, 0])
        ev[idx] = G[0, 0] + G[1, 1]
    return X, Y, gam, ev


def band_angles(x, y, g, width, min_frac=0.5, detrend_rows=True):
    """Radon transform of the field ``g`` at points (x, y): for each line direction θ (degrees from
    the horizontal, 0..179), the largest mean of g along strips of ``width``; returns the best θ in
    (0, 90) and in (90, 180) as inclinations to the horizontal, their scores (over the field's
    mean) and the field mean. With ``detrend_rows`` each row of equal y is first centred."""
    ok = np.isfinite(g)
    x, y, g = x[ok], y[ok], g[ok]
    g0 = g
    rid = np.unique(np.round(y, 12), return_inverse=True)[1]
    rmean = np.bincount(rid, weights=g) / np.bincount(rid)
    within = max(float(np.ptp(g[rid == k])) for k in range(rid.max() + 1))
    if detrend_rows:
        # remove the mean of each horizontal row: a barrel (strain larger at mid-height than near
        # the platens) is not a band, and an inclined band crossing the width adds equally to rows
        rows = np.unique(np.round(y, 12), return_inverse=True)[1]
        g = g - (np.bincount(rows, weights=g) / np.bincount(rows))[rows]
    xm, ym = x.mean(), y.mean()
    x = x - xm
    y = y - ym
    scores = np.zeros(180)
    offsets = np.zeros(180)
    for th in range(180):
        t = math.radians(th)
        s = -x * math.sin(t) + y * math.cos(t)
        b = np.floor((s - s.min()) / width).astype(int)
        cnt = np.bincount(b)
        tot = np.bincount(b, weights=g)
        good = cnt >= min_frac * np.median(cnt[cnt > 0])
        mean = np.where(good, tot / np.maximum(cnt, 1), -np.inf)
        best = int(np.argmax(mean))
        scores[th] = mean[best]
        offsets[th] = s.min() + (best + 0.5) * width
    a = int(np.argmax(scores[1:90])) + 1
    bb = int(np.argmax(scores[91:180])) + 91
    return {"rising": a, "rising_score": float(scores[a]), "falling": 180 - bb, "falling_score": float(scores[bb]),
            "lines": [[a, float(offsets[a]), float(xm), float(ym)], [bb, float(offsets[bb]), float(xm), float(ym)]],
            "within_row_spread": within / float(np.mean(g0)), "row_mean_spread": float(np.ptp(rmean)) / float(np.mean(g0)),
            "best": a if scores[a] >= scores[bb] else 180 - bb, "mean": float(np.mean(g0)), "scores": scores.tolist()}


def gauss_band(xy, g):
    """:func:`band_angles` of an FE² field ``g`` at Gauss points ``xy`` (N, 2), on strips one
    Gauss point spacing wide."""
    strip = float(np.min(np.diff(np.unique(np.round(xy[:, 0], 9)))))  # the Gauss point spacing
    return band_angles(xy[:, 0], xy[:, 1], g, strip, min_frac=0.3)


def band_contrast(angles):
    """1 + the best strip's excess over its rows / the field mean: near 1 no band."""
    return 1 + max(angles["rising_score"], angles["falling_score"]) / angles["mean"]


def fe2_side(name_dirs, run_if_missing, quick):
    """``{label: (curve, fields)}`` of the FE² runs at σ3 = 0.2 MPa; ``fields`` holds the reference
    Gauss point coordinates and γ_max at every step."""
    import h5py

    from yade_fe2.curves import read_curve

    out = {}
    for label, dirs in name_dirs.items():
        found = None
        for d in dirs:
            p = os.path.join(C.WORK, d, "s3_0.2MPa")
            if not os.path.isdir(p):
                p = os.path.join(C.WORK, d)
            if os.path.exists(os.path.join(p, "curve.csv")) and os.path.exists(os.path.join(p, "results.h5")):
                found = p
                break
        if found is None and run_if_missing and "100-grain" in label:
            from yade_fe2.fe2.biaxial import GemFactory

            found = os.path.join(C.WORK, "specimen_dem_fe2" + ("_quick" if quick else ""), "s3_0.2MPa")
            C.log(f"FE² run not found: running it in {found} ...")
            C.fe2_biaxial_run(found, GemFactory(SIGMA3, grains=100 if not quick else 50, seed=1, friction_deg=PHI),
                              sigma3=SIGMA3, axial_strain=0.05 if not quick else 0.02, steps=20 if not quick else 8,
                              mesh="2x4" if not quick else "1x2", mode="processes", workers=2, plots=True)
        if found is None:
            continue
        curve = read_curve(os.path.join(found, "curve.csv"))
        with h5py.File(os.path.join(found, "results.h5"), "r") as f:
            coords = f["points/coords"][:]
            steps = sorted(f["steps"].keys())
            gam = np.array([f["steps"][s]["gamma_max"][:] for s in steps])
        failed = os.path.join(found, "failed.json")
        out[label] = {"curve": curve, "coords": coords, "gamma": gam, "dir": os.path.relpath(found, os.path.dirname(C.HERE)),
                      "failure": C.read_json(failed, {}).get("failure")}
    return out


def summary_of(eyy, q, ev):
    k = int(np.argmax(q))
    # dilatancy rate -dε_v/dε_y over the last third of the curve after the peak... use the window
    # [peak, end] if it holds >= 3 points, else the last 3 points
    j0 = k if len(q) - k >= 3 else max(0, len(q) - 3)
    slope = float(np.polyfit(eyy[j0:], ev[j0:], 1)[0]) if len(q) - j0 >= 2 else float("nan")
    return {"peak_q": float(q[k]), "eps_at_peak": float(eyy[k]), "peak_is_last": k == len(q) - 1,
            "max_contraction": float(np.max(ev)), "eps_at_max_contraction": float(eyy[int(np.argmax(ev))]),
            "ev_end": float(ev[-1]), "eps_end": float(eyy[-1]), "dilatancy_rate_after_peak": -slope,
            "ev_at_3pc": float(np.interp(0.03, eyy, ev, right=np.nan)),
            "q_at_05pc": float(np.interp(0.005, eyy, q, right=np.nan)), "q_at_1pc": float(np.interp(0.01, eyy, q, right=np.nan))}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="400 grains, I = 4e-4, 2 %% (a few minutes)")
    ap.add_argument("--grains", type=int, default=None, help="about this many disks (default 5000; quick 400)")
    ap.add_argument("--inertial-number", type=float, default=None, help="default 5e-5 (quick 4e-4)")
    ap.add_argument("--axial-strain", type=float, default=None, help="default 0.05 (quick 0.02)")
    ap.add_argument("--record-every", type=float, default=None, help="axial strain between records (default 0.001)")
    ap.add_argument("--checkpoint-every", type=float, default=0.005)
    ap.add_argument("--membrane-every", type=int, default=20, help="DEM steps between membrane updates")
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args(argv)
    q = args.quick
    args.grains = args.grains or (400 if q else 5000)
    args.inertial_number = args.inertial_number or (4e-4 if q else 5e-5)
    args.axial_strain = args.axial_strain or (0.02 if q else 0.05)
    args.record_every = args.record_every or (0.001 if not q else 0.001)
    t0 = time.perf_counter()
    work = os.path.join(C.WORK, f"specimen_dem_{args.grains}_s{args.seed}_I{args.inertial_number:g}_{args.axial_strain:g}")
    default = (args.grains, args.inertial_number, args.axial_strain, args.seed) == (
        (400, 4e-4, 0.02, 1) if q else (5000, 5e-5, 0.05, 1))
    results = os.path.join(C.RESULTS, "specimen_dem" + ("_quick" if q else "") + (
        "" if default else f"_{args.grains}g_I{args.inertial_number:g}_s{args.seed}_{args.axial_strain:g}"))
    os.makedirs(results, exist_ok=True)

    rows, snaps, ref, radii, info, O = run_dem(args, work)
    # σ_y = P/L0 with L0 the specimen's width at the end of the consolidation (the wall gap, the
    # grains touching the walls), as FE² divides by its initial width; the run records P/W0 with
    # W0 the mean width between the outermost grains of the membrane bins (smaller: a bin's
    # outermost grain may sit back from the side)
    # σ_y is the mean of the top and the bottom platen: Cundall's local damping acts against each
    # grain's absolute velocity, so in a specimen moving downwards (not in a periodic cell, whose
    # grains move with the cell) it is a body force against the motion, and the moving top platen
    # carries more than the fixed bottom one (CSV: syy_top, syy_bottom)
    L0 = info["width"]
    for r in rows:
        top, bottom = r["syy"] * info["W0"] / L0, r["syy_bottom"] * info["W0"] / L0
        r["syy_top"], r["syy_bottom"], r["syy"] = top, bottom, 0.5 * (top + bottom)
        r["q"] = r["syy"] - SIGMA3
        r["stress_ratio"] = r["syy"] / SIGMA3
    info["L0"] = L0
    scene = os.path.join(work, "specimen_end.yade.gz")  # 2 MB for 5000 disks: kept in the cache, not committed
    O.save(scene)
    info["scene"] = os.path.relpath(scene, os.path.dirname(C.HERE))
    info.update(interior_structure(os.path.join(C.WORK, f"specimen_dem_{args.grains}_s{args.seed}_consolidated.yade.gz")))
    others = other_runs(args, work)
    write_curve(rows, os.path.join(results, "dem_curve.csv"))
    dem = {c: np.array([r[c] for r in rows]) for c in COLUMNS}
    s_dem = summary_of(dem["eyy"], dem["q"], dem["ev"])

    # strain fields of the DEM specimen
    d_mean = 0.5 * (DMIN + DMAX)
    box = (ref[:, 0].min(), ref[:, 0].max(), ref[:, 1].min(), ref[:, 1].max())
    kp = int(np.argmax(dem["q"]))
    kend = len(rows) - 1
    fields = {}
    for label, (a, b) in {"total_at_peak": (0, kp), "total_end": (0, kend),
                          "post_peak_increment": (kp, kend) if kend > kp else (max(0, kend - 5), kend)}.items():
        X, Y, g, ev = strain_field(snaps[a], snaps[b], 2 * d_mean, 2.5 * d_mean, box)
        fields[label] = (X, Y, g, ev, a, b)
    angles = {lab: band_angles(f[0].ravel(), f[1].ravel(), f[2].ravel(), 3 * d_mean) for lab, f in fields.items()}

    fe2 = fe2_side(FE2_DIRS, True, q)
    fe2_sum = {}
    for label, r in fe2.items():
        c = r["curve"]
        s = summary_of(-np.asarray(c["eyy"]), np.asarray(c["q"]), np.asarray(c["ev"]))
        xy = r["coords"]
        ang = gauss_band(xy, r["gamma"][-1])
        s.update({"band": ang, "dir": r["dir"], "failure": r["failure"], "steps": len(c["q"]) - 1, "points": len(xy)})
        fe2_sum[label] = s

    s_other = {}
    for label, o in others.items():
        e = np.array([r["eyy"] for r in o["rows"]])
        s_other[label] = summary_of(e, np.array([r["q"] for r in o["rows"]]), np.array([r["ev"] for r in o["rows"]]))
        s_other[label].update({"complete": o["complete"], "test_steps": o["rows"][-1]["dem_steps"],
                               "wall_time": o["rows"][-1]["wall_time"]})
    plots(dem, fe2, fields, angles, results, info, ref, snaps, radii, others)
    lines = table(args, info, s_dem, angles, fe2_sum, dem, time.perf_counter() - t0, s_other)
    with open(os.path.join(results, "table.md"), "w") as f:
        f.write("\n".join(lines))
    C.write_json({"args": vars(args), "info": info, "dem": s_dem,
                  "dem_band": {k: {kk: vv for kk, vv in v.items() if kk != "scores"} for k, v in angles.items()},
                  "other_dem_runs": s_other,
                  "fe2": {k: {kk: (vv if kk != "band" else {a: b for a, b in vv.items() if a != "scores"})
                              for kk, vv in v.items()} for k, v in fe2_sum.items()},
                  "machine": C.machine(), "wall_time": time.perf_counter() - t0,
                  "command": "/usr/bin/python3 validation/specimen_dem_study.py " + " ".join(sys.argv[1:] if argv is None else argv)},
                 os.path.join(results, "table.json"))
    print("\n".join(lines))


def plots(dem, fe2, fields, angles, results, info, ref, snaps, radii, others):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a1, a2) = plt.subplots(2, 1, figsize=(6.5, 7.5), sharex=True)
    a1.plot(100 * dem["eyy"], dem["q"] / 1e6, "k-", lw=1.6, label=f"DEM specimen, {info['n_grains']} disks, I = {info['inertial_number']:g}")
    a2.plot(100 * dem["eyy"], 100 * dem["ev"], "k-", lw=1.6)
    for (label, o), col in zip(others.items(), ("0.5", "0.7", "tab:gray", "tab:brown")):
        e = 100 * np.array([r["eyy"] for r in o["rows"]])
        a1.plot(e, np.array([r["q"] for r in o["rows"]]) / 1e6, "-", color=col, lw=1.0, label=label)
        a2.plot(e, 100 * np.array([r["ev"] for r in o["rows"]]), "-", color=col, lw=1.0)
    for label, r in fe2.items():
        c = r["curve"]
        a1.plot(-100 * np.asarray(c["eyy"]), np.asarray(c["q"]) / 1e6, "o-", ms=3, label=label)
        a2.plot(-100 * np.asarray(c["eyy"]), 100 * np.asarray(c["ev"]), "o-", ms=3)
    a1.set_ylabel("deviator q = σ_y − σ3 [MPa]")
    a2.set_ylabel("ε_v = 1 − V/V0 [%] (contraction +)")
    a2.set_xlabel("axial strain ε_y = ΔH/H0 [%]")
    a1.set_title("σ3 = 0.2 MPa, φ = 25°, rough platens")
    a1.legend(fontsize=8)
    for a in (a1, a2):
        a.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(os.path.join(results, "curves.png"), dpi=110)
    plt.close(fig)

    n = len(fields) + 1
    fig, axes = plt.subplots(1, n, figsize=(3.2 * n, 5.6))
    for ax, (label, (X, Y, g, ev, a, b)) in zip(axes, fields.items()):
        im = ax.pcolormesh(1e3 * X, 1e3 * Y, 100 * g, shading="nearest", cmap="viridis")
        fig.colorbar(im, ax=ax, shrink=0.7, label="γ_max [%]")
        ang = angles[label]
        L = 1e3 * (np.nanmax(Y) - np.nanmin(Y))
        for (th, off, xm, ym), ls in zip(ang["lines"], ("w--", "w:")):
            t = math.radians(th)
            cx, cy = 1e3 * (xm - off * math.sin(t)), 1e3 * (ym + off * math.cos(t))  # a point of the strip's axis
            ax.plot([cx - L * math.cos(t), cx + L * math.cos(t)], [cy - L * math.sin(t), cy + L * math.sin(t)], ls, lw=1)
        ax.set_xlim(1e3 * np.nanmin(X), 1e3 * np.nanmax(X))
        ax.set_ylim(1e3 * np.nanmin(Y), 1e3 * np.nanmax(Y))
        ax.set_aspect("equal")
        ax.set_title(f"{label.replace('_', ' ')}\nε_y {100 * dem['eyy'][a]:.1f}→{100 * dem['eyy'][b]:.1f} %; "
                     f"{ang['rising']}° / {ang['falling']}°", fontsize=8)
        ax.set_xlabel("x [mm] (reference)")
    ax = axes[-1]
    u = snaps[-1] - ref
    from matplotlib.collections import EllipseCollection

    xy = 1e3 * snaps[-1]
    ec = EllipseCollection(2e3 * radii, 2e3 * radii, 0.0, units="xy", offsets=xy, offset_transform=ax.transData,
                           cmap="coolwarm", linewidths=0)
    ec.set_array(1e3 * u[:, 0])
    ax.add_collection(ec)
    fig.colorbar(ec, ax=ax, shrink=0.7, label="u_x [mm]")
    ax.set_xlim(xy[:, 0].min() - 0.5, xy[:, 0].max() + 0.5)
    ax.set_ylim(xy[:, 1].min() - 0.5, xy[:, 1].max() + 0.5)
    ax.set_aspect("equal")
    ax.set_title("deformed, colour u_x [mm]", fontsize=8)
    fig.tight_layout()
    fig.savefig(os.path.join(results, "dem_gamma.png"), dpi=120)
    plt.close(fig)


def table(args, info, s_dem, angles, fe2_sum, dem, wall, s_other):
    f = C.fmt
    n = info["n_grains"]
    hdr = ["quantity", f"DEM specimen ({n} disks)"] + list(fe2_sum)
    band_end = angles["total_end"]
    band_inc = angles["post_peak_increment"]
    rows = [
        ["specimen W × H [mm]", f"{1e3 * info['L0']:.1f} × {1e3 * info['H0']:.1f}"] + ["50 × 100"] * len(fe2_sum),
        ["peak q / DEM peak q", "1"] + [f(s["peak_q"] / s_dem["peak_q"], ".3f") for s in fe2_sum.values()],
        ["q at ε_y = 0.5 % / 1 % [MPa]", f"{s_dem['q_at_05pc'] / 1e6:.4f} / {s_dem['q_at_1pc'] / 1e6:.4f}"]
        + [f"{s['q_at_05pc'] / 1e6:.4f} / {s['q_at_1pc'] / 1e6:.4f}" for s in fe2_sum.values()],
        ["peak deviator q [MPa]", f(s_dem["peak_q"] / 1e6)] + [f(s["peak_q"] / 1e6) for s in fe2_sum.values()],
        ["peak stress ratio σ1/σ3", f(1 + s_dem["peak_q"] / SIGMA3)] + [f(1 + s["peak_q"] / SIGMA3) for s in fe2_sum.values()],
        ["sin φ'_peak = q/(q + 2σ3) → φ' [°]", f(math.degrees(math.asin(s_dem["peak_q"] / (s_dem["peak_q"] + 2 * SIGMA3))), ".1f")]
        + [f(math.degrees(math.asin(s["peak_q"] / (s["peak_q"] + 2 * SIGMA3))), ".1f") for s in fe2_sum.values()],
        ["ε_y at peak [%]", f(100 * s_dem["eps_at_peak"], ".2f") + (" (last record)" if s_dem["peak_is_last"] else "")]
        + [f(100 * s["eps_at_peak"], ".2f") + (" (last step)" if s["peak_is_last"] else "") for s in fe2_sum.values()],
        ["max contraction ε_v [%] (at ε_y [%])", f"{100 * s_dem['max_contraction']:.3f} ({100 * s_dem['eps_at_max_contraction']:.2f})"]
        + [f"{100 * s['max_contraction']:.3f} ({100 * s['eps_at_max_contraction']:.2f})" for s in fe2_sum.values()],
        ["ε_v at ε_y = 3 % [%]", f(100 * s_dem["ev_at_3pc"], ".3f")] + [f(100 * s["ev_at_3pc"], ".3f") for s in fe2_sum.values()],
        ["ε_v at the end [%] (ε_y [%])", f"{100 * s_dem['ev_end']:.3f} ({100 * s_dem['eps_end']:.2f})"]
        + [f"{100 * s['ev_end']:.3f} ({100 * s['eps_end']:.2f})" for s in fe2_sum.values()],
        ["dilatancy rate −dε_v/dε_y from the peak to the end", f(s_dem["dilatancy_rate_after_peak"], ".3f")]
        + [f(s["dilatancy_rate_after_peak"], ".3f") for s in fe2_sum.values()],
        ["band inclination to horizontal, rising / falling arm [°] (total γ at the end)",
         f"{band_end['rising']} / {band_end['falling']}"]
        + [f"{s['band']['rising']} / {s['band']['falling']} ({s['points']} Gauss points)" for s in fe2_sum.values()],
        ["band inclination, post-peak increment [°]", f"{band_inc['rising']} / {band_inc['falling']}"] + ["—"] * len(fe2_sum),
        ["band contrast: 1 + (best strip's excess γ over its rows) / field mean (end)",
         f"{band_contrast(band_end):.2f}"]
        + [f"{band_contrast(s['band']):.2f}" for s in fe2_sum.values()],
        ["top − bottom platen stress, median |Δσ_y| / q over the records (dynamics)",
         f(float(np.median(np.abs(dem["syy_top"][1:] - dem["syy_bottom"][1:]) / np.maximum(dem["q"][1:], 1e3))), ".3f")]
        + ["0 (static)"] * len(fe2_sum),
        ["γ_max at the end: largest spread within a row / spread of the row means (in field means)",
         f"{band_end['within_row_spread']:.2f} / {band_end['row_mean_spread']:.2f}"]
        + [f"{s['band']['within_row_spread']:.2f} / {s['band']['row_mean_spread']:.2f}" for s in fe2_sum.values()],
    ]
    phi_p = math.asin(s_dem["peak_q"] / (s_dem["peak_q"] + 2 * SIGMA3))
    r_dil = s_dem["dilatancy_rate_after_peak"]
    psi = math.degrees(math.asin(r_dil / (2 + r_dil))) if np.isfinite(r_dil) and r_dil > -1 else float("nan")
    other_lines = []
    if s_other:
        other_lines = ["Other DEM runs of the same specimen size (rate check / another packing):", "",
                       C.md_table(["run", "peak q [MPa]", "ε_y at peak [%]", "max contraction ε_v [%]", "ε_v at the end [%]",
                                   "DEM steps", "wall [s]"],
                                  [[f"**this run**, I = {args.inertial_number:g}", f(s_dem["peak_q"] / 1e6),
                                    f(100 * s_dem["eps_at_peak"], ".2f"), f(100 * s_dem["max_contraction"], ".3f"),
                                    f"{100 * s_dem['ev_end']:.3f} at {100 * s_dem['eps_end']:.2f} %", info["test_steps"],
                                    f"{info['test_wall_time']:.0f}"]]
                                  + [[k, f(v["peak_q"] / 1e6), f(100 * v["eps_at_peak"], ".2f"), f(100 * v["max_contraction"], ".3f"),
                                      f"{100 * v['ev_end']:.3f} at {100 * v['eps_end']:.2f} %" + ("" if v["complete"] else " (unfinished)"),
                                      v["test_steps"], f"{v['wall_time']:.0f}"] for k, v in s_other.items()]), ""]
        same = [(float(k.split("I = ")[1]), v["peak_q"]) for k, v in s_other.items()
                if k.startswith(f"DEM seed {args.seed},") and v["complete"]] + [(args.inertial_number, s_dem["peak_q"])]
        if len(same) >= 2:
            I, pq = np.array(same).T
            slope, q0 = np.polyfit(I, pq, 1)
            other_lines += [f"Peak q against I (seed {args.seed}, {len(same)} rates): least-squares line q = {q0 / 1e6:.4f} MPa "
                            f"+ {slope / 1e6:.4g} MPa × I, i.e. q(I → 0) ≈ {q0 / 1e6:.3f} MPa (σ1/σ3 = {1 + q0 / SIGMA3:.3f}); "
                            "the DEM peak is not yet rate-independent at these rates.", ""]
    lines = [f"# FE² against a DEM specimen{' (quick)' if args.quick else ''}: biaxial, σ3 = 0.2 MPa, φ = 25°, rough platens", "",
             f"DEM: {n} disks (diameters 0.3–0.6 mm uniform; kn 5e4, kt 3.5e4 N/m, φ 25°, t 1 mm: the cells' law), "
             f"specimen {1e3 * info['L0']:.1f} mm × {1e3 * info['H0']:.1f} mm "
             f"(≈ {info['L0'] / 0.45e-3:.0f} × {info['H0'] / 0.45e-3:.0f} mean diameters; the FE² specimen is 50 × 100 mm), "
             f"compacted frictionless by servo walls to 0.2 MPa (void ratio {info['void_ratio_interior']:.3f} and "
             f"coordination {info['coordination_interior']:.2f} more than 2 d_max from the walls, {info['void_ratio_box']:.3f} and "
             f"{info['coordination']:.2f} over the whole box; the 100-grain cell: 0.178 and 4.24), then friction on, flexible membrane of horizontal dead forces on the "
             f"outermost grain of each side bin (one mean diameter high), grains touching the platens glued to them "
             f"(rough); inertial number I = {args.inertial_number:g} (ε̇ = {info['strain_rate']:.3g} /s, platen speed "
             f"{info['platen_velocity'] * 1e3:.3g} mm/s), local damping {DAMPING}, dt {info['dt']:.3g} s, "
             f"{info['test_steps']} DEM steps in {info['test_wall_time']:.0f} s for the test "
             f"(+ {info['consolidation_steps']} steps, {info.get('consolidation_wall_time', float('nan')):.0f} s of compaction), "
             f"one thread, nice 10, {time.strftime('%Y-%m-%d %H:%M')}.", "",
             "FE²: " + "; ".join(f"{k}: `{s['dir']}` ({s['steps']} steps"
                                 + (", stopped: Newton stagnated after the cutbacks" if s["failure"] else "") + ")"
                                 for k, s in fe2_sum.items())
             + " — runs of validation/fe2_biaxial_study.py and validation/mesh_study.py (5 cm × 10 cm, rough platens, "
             "σ3 = 0.2 MPa, φ = 25°, one seed-1 cell copied to every Gauss point), reused.", "",
             *cell_reference_lines(), 
             C.md_table(hdr, rows), "",
             *other_lines,
             f"Band angle theories with the DEM's figures: Mohr–Coulomb 45° + φ'/2 with its peak φ' = {math.degrees(phi_p):.1f}°: "
             f"{45 + math.degrees(phi_p) / 2:.1f}° (with FE²'s fitted φ' = 32.5°: {45 + 32.5 / 2:.1f}°); Roscoe 45° + ψ/2 with "
             f"the dilatancy angle of its post-peak rate, sin ψ = r/(2 + r), r = −dε_v/dε_y = {r_dil:.3f}: ψ = {psi:.1f}°, "
             f"{45 + psi / 2:.1f}°; Arthur 45° + (φ' + ψ)/4: {45 + (math.degrees(phi_p) + psi) / 4:.1f}°.", "",
             "Band angles: inclination to the horizontal (σ3 direction) of the straight strip (3 d_mean wide for DEM, "
             "the smallest Gauss point spacing for FE²) of largest mean γ_max, searched separately for the rising (0–90°) and the falling (90–180°) "
             "arm; a contrast near 1 means no band. A barrel (strain concentrated at mid-height, uniform across the "
             "width) has a small spread within rows beside the spread of its row means; a band a large one. The FE² fields "
             "have 32 (2 × 4), 128 (4 × 8) or 512 (8 × 16) Gauss points: their angles are coarse figures.", "",
             f"This invocation took {wall:.0f} s (the DEM runs, cached, are timed above). Figures: curves.png (DEM and FE² curves), dem_gamma.png (DEM γ_max "
             "fields with the two band lines found, and the deformed specimen), dem_curve.csv; the final YADE scene: "
             f"`{info['scene']}` (git-ignored cache, 2 MB; `yade` opens it)."]
    return lines


if __name__ == "__main__":
    main()

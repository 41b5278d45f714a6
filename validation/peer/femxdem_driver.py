"""Driver of the peer, YADE FEMxDEM (Guo & Zhao), as Debian ships it — for validation only.

Runs in its own process (``validation/peer_study.py`` starts it with the environment below) and
never edits a system file. The peer is Debian's ``yade/FEMxDEM/msFEM2D.py`` + ``simDEM.py``
imported as they are from YADE's python folder, with three run-time work-arounds:

- ``simDEM`` does ``from yadeimport import *`` (a symlink to the ``yade`` executable that its
  users must create by hand): a module ``yadeimport`` holding ``from yade import *`` is put in
  ``sys.modules`` first (YADE's library folder on ``sys.path`` as ``/usr/bin/yade`` does);
- ``msFEM2D`` calls ``input("Press Enter…")`` if the direct solver is missing: its module-level
  ``input`` is replaced by a function that raises (never a prompt);
- ``msFEM2D.get_pool`` refuses one process: with ``--processes 1`` it gets an in-process pool
  whose ``map`` is Python's (the peer has no serial mode); ``--processes 2`` is the peer's own
  ``multiprocessing.Pool``.

``biaxialSmooth.py`` and ``saveGauss.py`` (which fail under Python 3: ``file(...)``) are not
used: the load loop below is biaxialSmooth's (same domain type, boundary conditions, traction
post-processing), on a smaller mesh and with measurements added.

Commands (each writes one JSON file):

``prepare --out DIR/0.yade.gz``
    the RVE as ``examples/FEMxDEM/prepareRVE.py`` makes it — ``makeCloud`` of 400 spheres
    (rMean 5 mm, rRelFuzz 0.4, seed 1) in a 0.24 m periodic cell 0.1 m deep, disks of 0.1 m
    thickness (``blockedDOFs 'zXY'``), frictionless ``PeriTriaxController`` compaction to
    σ = 0.1 MPa (relStressTol 1e-3, maxUnbalanced 1e-3, damping 0.1), then friction 0.5 rad,
    velocities zeroed, saved — with one stated change when ``--kn`` is given: constant contact
    stiffnesses ``kn``, ``ks = poisson·kn`` (``MatchMaker``) instead of FrictMat's
    radius-dependent ``kn = 2E r1 r2/(r1 + r2)``, so that our GEM (one kn per cell) can run the
    very same contact law.

``run --workdir DIR --mesh NXxNY --steps N``
    biaxialSmooth's loading (smooth platens, σ3 = 0.1 MPa on the sides, top displaced by
    1e-4 m = Δε 1e-3 per step, bottom centre node fixed laterally) on an NX × NY Q8 finley
    mesh with 2 × 2 Gauss points (the peer's ``integrationOrder=2``), every Gauss point
    loading ``DIR/0.yade.gz`` (its ``initLoad``). Per step: wall time of ``prob.solve`` (the
    peer's Newton loop with its DEM calls), the peer's iterations and relative errors (parsed
    from its verbose output), σ_y the way biaxialSmooth computes it (projected stress,
    traction integrated over the top), the Gauss-point mean stress, the area, and the
    **equilibrium of every cell as the peer returned it**: each scene string is loaded and its
    stored interaction forces summed on the grains (our relative unbalanced force: max over
    grains of |net force| and |net moment|/radius over the mean contact force, and YADE's
    definition: mean |net force| / mean contact force), then YADE's own
    ``unbalancedForce()`` after one step with the integrator off (forces recomputed at the
    same positions). This check is outside the timed part.

Environment: ``PYTHONPATH=/usr/lib/python3-escript``, ``LD_LIBRARY_PATH=/usr/lib/python3-escript/lib``
(what ``run-escript3`` sets), Debian's ``/usr/bin/python3``.
"""
import argparse
import contextlib
import glob
import io
import json
import math
import os
import re
import sys
import time
import types

import numpy as np

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def use_repo():
    """Our package from this working tree when its extension is built in place (as
    validation/_common.py does), else the installed one."""
    if glob.glob(os.path.join(REPO, "yade_fe2", "_core*.so")) and REPO not in sys.path:
        sys.path.insert(0, REPO)


def log(*a):
    print(*a, file=sys.stderr, flush=True)


def yade_dirs():
    py = sorted(glob.glob("/usr/lib/*/yade-double/py"))
    if not py:
        raise SystemExit("YADE's python folder /usr/lib/*/yade-double/py was not found")
    return py[0], os.path.join(py[0], "yade", "FEMxDEM")


def import_yade():
    py, femxdem = yade_dirs()
    if py not in sys.path:
        sys.path.insert(1, py)
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    with contextlib.redirect_stdout(sys.stderr):
        import yade  # noqa: F401
        import yade.utils  # noqa: F401
    if "yadeimport" not in sys.modules:  # the peer's `from yadeimport import *`
        mod = types.ModuleType("yadeimport")
        exec("from yade import *\nfrom yade import utils, pack\n", mod.__dict__)
        sys.modules["yadeimport"] = mod
    return sys.modules["yadeimport"].__dict__, femxdem


# ----------------------------------------------------------------------------- prepare (RVE)
def prepare(args):
    Y, _ = import_yade()
    O = Y["O"]
    pack, utils = Y["pack"], Y["utils"]
    Matrix3, Vector3 = utils.Matrix3, utils.Vector3
    t0 = time.perf_counter()
    O.resetThisScene()
    O.materials.append(Y["FrictMat"](young=args.young, poisson=args.poisson, frictionAngle=0.0))
    sp = pack.SpherePack()
    size = args.size
    sp.makeCloud(minCorner=(0, 0, .05), maxCorner=(size, size, .05), rMean=args.rmean, rRelFuzz=args.fuzz,
                 num=args.n, periodic=True, seed=args.seed)
    sp.toSimulation()
    O.cell.hSize = Matrix3(size, 0, 0, 0, size, 0, 0, 0, .1)
    for p in O.bodies:
        p.state.blockedDOFs = 'zXY'
        p.state.mass = 2650 * 0.1 * math.pi * p.shape.radius ** 2
        inertia = 0.5 * p.state.mass * p.shape.radius ** 2
        p.state.inertia = (.5 * inertia, .5 * inertia, inertia)
    O.dt = utils.PWaveTimeStep()
    if args.kn:
        ip2 = Y["Ip2_FrictMat_FrictMat_FrictPhys"](kn=Y["MatchMaker"](algo="val", val=args.kn),
                                                   ks=Y["MatchMaker"](algo="val", val=args.poisson * args.kn))
    else:
        ip2 = Y["Ip2_FrictMat_FrictMat_FrictPhys"]()
    O.engines = [
        Y["ForceResetter"](),
        Y["InsertionSortCollider"]([Y["Bo1_Sphere_Aabb"]()]),
        Y["InteractionLoop"]([Y["Ig2_Sphere_Sphere_ScGeom"]()], [ip2], [Y["Law2_ScGeom_FrictPhys_CundallStrack"]()]),
        Y["PeriTriaxController"](dynCell=True, goal=(-args.pressure, -args.pressure, 0), stressMask=3,
                                 relStressTol=.001, maxUnbalanced=.001, maxStrainRate=(.5, .5, .0),
                                 doneHook="import builtins; builtins._peer_rve_done = True; O.pause()",
                                 label="biax"),
        Y["NewtonIntegrator"](damping=.1),
    ]
    import builtins
    import __main__
    __main__.O = O  # the doneHook runs in __main__
    builtins._peer_rve_done = False
    while not builtins._peer_rve_done:
        O.run(20000, True)
        log(f"  prepareRVE: iter {O.iter}, stress {[round(x) for x in utils.getStress().diagonal()]}, "
            f"unbalanced {utils.unbalancedForce():.3g}")
        if O.iter > args.max_iter:
            raise SystemExit(f"prepareRVE did not finish within {args.max_iter} DEM steps")
    # the example's term()
    O.engines = O.engines[:3] + O.engines[4:]
    stress = utils.getStress()
    unb = utils.unbalancedForce()
    utils.setContactFriction(args.friction)
    O.cell.trsf = Matrix3.Identity
    O.cell.velGrad = Matrix3.Zero
    for p in O.bodies:
        p.state.vel = Vector3.Zero
        p.state.angVel = Vector3.Zero
        p.state.refPos = p.state.pos
        p.state.refOri = p.state.ori
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    O.save(args.out)
    info = {"path": args.out, "n": len(O.bodies), "dem_steps": int(O.iter), "dt": float(O.dt),
            "stress": [float(stress[0, 0]), float(stress[1, 1]), float(stress[0, 1])],
            "unbalanced_at_save": float(unb), "hsize": [[float(O.cell.hSize[i, j]) for j in range(3)] for i in range(3)],
            "young": args.young, "poisson": args.poisson, "kn": args.kn, "ks": args.poisson * args.kn if args.kn else None,
            "friction_rad": args.friction, "seed": args.seed, "rmean": args.rmean, "fuzz": args.fuzz,
            "wall_time": time.perf_counter() - t0}
    with open(args.json, "w") as f:
        json.dump(info, f, indent=1)
    log(f"  prepareRVE done in {info['wall_time']:.1f} s, {info['dem_steps']} DEM steps, stress {info['stress']}")


# ----------------------------------------------------------------------------- equilibrium
def cell_equilibrium(Y, scene, material):
    """Equilibrium of one peer cell scene string: from the stored forces (as the peer read its
    stress), and YADE's unbalancedForce() after one step with the integrator off."""
    use_repo()
    from yade_fe2.gem import equilibrium_residual
    from yade_fe2.yadeio import cell_from_scene

    O = Y["O"]
    O.stringToScene(scene)
    cell = cell_from_scene(material=material)
    c = cell.contacts
    l = cell.branch_vectors()
    n = l / np.linalg.norm(l, axis=1)[:, None]
    t = np.column_stack([-n[:, 1], n[:, 0]])
    f = c.fn[:, None] * n + c.ft[:, None] * t
    net = np.zeros((cell.n_grains, 2))
    np.add.at(net, c.i, f)
    np.add.at(net, c.j, -f)
    mean_f = float(np.mean(np.hypot(c.fn, c.ft)))
    ours = equilibrium_residual(cell)
    yade_def = float(np.mean(np.linalg.norm(net, axis=1)) / mean_f)
    yade_max = float(np.max(np.linalg.norm(net, axis=1)) / mean_f)
    st = Y["utils"].getStress()
    for e in O.engines:
        if type(e).__name__ == "NewtonIntegrator":
            e.dead = True
    O.step()
    ub = float(Y["utils"].unbalancedForce())
    ubmax = float(Y["utils"].unbalancedForce(useMaxForce=True))
    return {"rel_unbalanced_ours": float(ours), "unbalanced_yade_def_stored": yade_def,
            "max_unbalanced_yade_def_stored": yade_max, "yade_unbalancedForce": ub,
            "yade_unbalancedForce_max": ubmax, "contacts": int(len(c)), "mean_contact_force": mean_f,
            "stress_stored": [float(st[0, 0]), float(st[1, 1]), float(0.5 * (st[0, 1] + st[1, 0]))]}


# ----------------------------------------------------------------------------- run (biaxialSmooth)
class SerialPool:
    """What ``multiprocessing.Pool`` offers the peer, in this process."""

    def map(self, fn, items):
        return list(map(fn, items))

    def close(self):
        pass


_NOT = re.compile(r"Not converged after (\d+) iteration\(s\)! Relative error: (\S+)")
_YES = re.compile(r"Convergence reached after (\d+) iteration\(s\)! Relative error: (\S+)")


def run(args):
    Y, femxdem = import_yade()
    if femxdem not in sys.path:
        sys.path.append(femxdem)
    import esys.escript as es
    from esys.escript import util
    from esys.escript.pdetools import Projector
    from esys.finley import Rectangle
    import msFEM2D

    def no_prompt(*a, **k):
        raise RuntimeError("the peer asked for keyboard input: " + " ".join(map(str, a)))

    msFEM2D.input = no_prompt
    peer_get_pool = msFEM2D.get_pool
    msFEM2D.get_pool = lambda mpi=False, threads=1: SerialPool() if threads <= 1 and not mpi else peer_get_pool(mpi, threads)
    use_repo()
    from yade_fe2.cell import Material

    material = Material(kn=args.kn, kt=args.poisson * args.kn, friction_deg=math.degrees(args.friction), thickness=0.1)
    os.chdir(args.workdir)  # initLoad reads ./0.yade.gz
    nx, ny = (int(v) for v in args.mesh.lower().split("x"))
    lx, ly = 0.05, 0.1
    vel, confining = -1e-3 * ly, -args.sigma3
    t_setup = time.perf_counter()
    dom = Rectangle(l0=lx, l1=ly, n0=nx, n1=ny, order=2, integrationOrder=2)
    ng = 4 * nx * ny
    if es.Function(dom).getX().getNumberOfDataPoints() != ng:
        raise SystemExit("unexpected number of Gauss points")
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        prob = msFEM2D.MultiScale(domain=dom, ng=ng, np=args.processes, random=False, rtol=args.rtol,
                                  usePert=False, verbose=True)
    setup_time = time.perf_counter() - t_setup
    x = dom.getX()
    bx = es.FunctionOnBoundary(dom).getX()
    topSurf = es.whereZero(bx[1] - es.sup(bx[1]))
    Dbc = es.whereZero(x[1]) * [0, 1] + es.whereZero(x[1] - ly) * [0, 1] + es.whereZero(x[1]) * es.whereZero(x[0] - .5 * lx) * [1, 1]
    Vbc = es.whereZero(x[1]) * [0, 0] + es.whereZero(x[1] - ly) * [0, vel] + es.whereZero(x[1]) * es.whereZero(x[0] - .5 * lx) * [0, 0]
    Nbc = es.whereZero(bx[0]) * [-confining, 0] + es.whereZero(bx[0] - lx) * [confining, 0]

    def observe(dom, stress):
        sig = Projector(dom)(stress)
        traction = es.matrix_mult(es.interpolate(sig, es.FunctionOnBoundary(dom)), dom.getNormal())
        forceTop = es.integrate(traction * topSurf, where=es.FunctionOnBoundary(dom))
        lengthTop = es.integrate(topSurf, where=es.FunctionOnBoundary(dom))
        area = es.integrate(es.Scalar(1.0, es.Function(dom)))
        pts = np.array(stress.toListOfTuples()).reshape(-1, 2, 2)
        return {"syy_top": float(forceTop[1] / lengthTop), "force_top": float(forceTop[1]), "length_top": float(lengthTop),
                "area": float(area), "syy_points_mean": float(pts[:, 1, 1].mean()), "sxx_points_mean": float(pts[:, 0, 0].mean()),
                "syy_points": [float(v) for v in pts[:, 1, 1]], "sxx_points": [float(v) for v in pts[:, 0, 0]]}

    check = list(range(ng)) if args.check == "all" else [int(v) for v in args.check.split(",") if v.strip()]

    def equilibrium():
        scenes = prob._MultiScale__scenes
        return {str(i): cell_equilibrium(Y, scenes[i], material) for i in check}

    rows = [dict(step=0, eyy=0.0, wall_time=0.0, iterations=0, errors=[], **observe(prob.getDomain(), prob.getCurrentStress()))]
    rows[0]["cells"] = equilibrium() if args.check_initial else {}
    area0 = rows[0]["area"]
    out = {"mesh": [nx, ny], "points": ng, "element": "Q8 (finley order 2), 2x2 Gauss", "processes": args.processes,
           "rtol": args.rtol, "sigma3": args.sigma3, "setup_time": setup_time, "rows": rows}
    log(f"  peer: {nx}x{ny} Q8 = {ng} cells, {args.processes} process(es), set-up {setup_time:.1f} s")
    for k in range(1, args.steps + 1):
        prob.initialize(f=Nbc, specified_u_mask=Dbc, specified_u_val=Vbc)
        buf = io.StringIO()
        t0 = time.perf_counter()
        with contextlib.redirect_stdout(buf):
            prob.solve(iter_max=args.iter_max)
        wall = time.perf_counter() - t0
        text = buf.getvalue()
        # "Not converged after 0" carries the peer's initial err = 1.0, not a measured error
        errs = [float(m.group(2)) for m in _NOT.finditer(text) if m.group(1) != "0"]
        done = _YES.search(text)
        its = int(done.group(1)) if done else None
        if done:
            errs.append(float(done.group(2)))
        row = {"step": k, "eyy": -1e-3 * k, "wall_time": wall, "iterations": its, "errors": errs,
               "dem_calls": 1 + sum(1 for e in errs if e > args.rtol * 1e-3)}
        row.update(observe(prob.getDomain(), prob.getCurrentStress()))
        t1 = time.perf_counter()
        row["cells"] = equilibrium()
        row["check_time"] = time.perf_counter() - t1
        row["ev"] = 1.0 - row["area"] / area0
        rows.append(row)
        res = [v["rel_unbalanced_ours"] for v in row["cells"].values()]
        ub = [v["yade_unbalancedForce"] for v in row["cells"].values()]
        log(f"  peer step {k}/{args.steps}: {wall:.1f} s, {its} iterations (errors {' '.join(f'{e:.2g}' for e in errs)}), "
            f"σ_y {row['syy_top'] / 1e3:.1f} kPa; cells: rel. unbalanced force {min(res):.3g}–{max(res):.3g}, "
            f"YADE unbalancedForce {min(ub):.3g}–{max(ub):.3g}")
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)
    prob.exitSimulation()
    with open(args.json, "w") as f:
        json.dump(out, f, indent=1)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    p = sub.add_parser("prepare")
    p.add_argument("--out", required=True)
    p.add_argument("--json", required=True)
    p.add_argument("--n", type=int, default=400)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--size", type=float, default=0.24)
    p.add_argument("--rmean", type=float, default=0.005)
    p.add_argument("--fuzz", type=float, default=0.4)
    p.add_argument("--young", type=float, default=6e8)
    p.add_argument("--poisson", type=float, default=0.8)
    p.add_argument("--kn", type=float, default=0.0, help="constant kn [N/m] (0: FrictMat's radius-dependent one)")
    p.add_argument("--pressure", type=float, default=1e5)
    p.add_argument("--friction", type=float, default=0.5, help="contact friction after packing [rad]")
    p.add_argument("--max-iter", type=int, default=2_000_000)
    r = sub.add_parser("run")
    r.add_argument("--workdir", required=True)
    r.add_argument("--json", required=True)
    r.add_argument("--mesh", default="1x2")
    r.add_argument("--steps", type=int, default=3)
    r.add_argument("--processes", type=int, default=1)
    r.add_argument("--rtol", type=float, default=1e-2)
    r.add_argument("--iter-max", type=int, default=100)
    r.add_argument("--sigma3", type=float, default=1e5)
    r.add_argument("--kn", type=float, required=True, help="the cells' kn (for reading their contacts)")
    r.add_argument("--poisson", type=float, default=0.8)
    r.add_argument("--friction", type=float, default=0.5)
    r.add_argument("--check", default="all", help="cells whose equilibrium is measured: all or indices")
    r.add_argument("--check-initial", action="store_true")
    args = ap.parse_args(argv)
    args.json = os.path.abspath(args.json)
    if args.cmd == "prepare":
        args.out = os.path.abspath(args.out)
        prepare(args)
    else:
        args.workdir = os.path.abspath(args.workdir)
        run(args)


if __name__ == "__main__":
    main()

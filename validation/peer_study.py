"""Peer comparison (issue 5, study 8): YADE FEMxDEM and ours on the same reduced problem, one run.

The problem is the peer's own 2D example, ``biaxialSmooth``, reduced: a 50 mm × 100 mm specimen,
smooth platens, σ3 = 0.1 MPa on the sides, Δε = 1e-3 per load step, on a small mesh (``--mesh``,
default 2x2; ``--quick`` 1x2) for a few steps (``--steps``, default 10; ``--quick`` 3).

The same cell at every Gauss point of both codes, made by the peer's recipe: the RVE of
``examples/FEMxDEM/prepareRVE.py`` (400 disks, rMean 5 mm ± 40 %, seed 1, frictionless periodic
compaction to 0.1 MPa by YADE's ``PeriTriaxController``, then friction 0.5 rad), with one change
so that both codes have the same contact law: constant stiffnesses ``kn = 3e6 N/m``,
``ks = 0.8 kn`` (the example's FrictMat gives ``kn = 2E r1 r2/(r1 + r2)``, 1.8e6–4.2e6 N/m for
these radii with E = 6e8 Pa; 3e6 is its value for two mean disks; our GEM has one kn per cell).
The peer's saved scene ``0.yade.gz`` is read by the peer as it is (its ``initLoad``) and
imported into ours by ``yade_fe2.yadeio.import_scene`` (thickness 0.1 m, the peer's cell depth,
so both codes' stresses are the same Love–Weber sums over the same volume).

- **Peer**: Debian's ``yade/FEMxDEM/msFEM2D.py`` + ``simDEM.py`` (python3-escript finley, Q8
  elements with 2 × 2 Gauss points, modified Newton with the affine contact tangent, convergence
  ‖du‖/‖u‖ < 1e-2, every cell a dynamic YADE DEM run of ``1e5·|Δε|`` time steps per call),
  driven by ``validation/peer/femxdem_driver.py`` in its own process (run-time work-arounds for
  its Python-3 bugs, no system file edited; see that file).
- **Ours**: ``yade_fe2.fe2.run_biaxial`` with a ``GemFactory`` holding the imported cell, Q4
  elements with 2 × 2 Gauss points (as many cells as the peer), cells in static equilibrium to
  1e-8 at every macro iteration, full Newton with the condensed tangents to a force residual of
  1e-6.

Both run with ``--workers`` processes (default 1: ours serial, the peer with an in-process pool;
2: ours ``processes`` mode, the peer its own ``multiprocessing.Pool(2)``). Measured: wall time
per load step, macro Newton iterations, the curves (σ_y, deviator q, ε_v against ε_y), and the
**equilibrium of every cell after every step**, on the same definition for both codes:
``max over grains (|net force|, |net moment|/radius) / mean contact force`` of the stored
contact forces (``yade_fe2.gem.equilibrium_residual``: the state each code read its stress
from), and for the peer also YADE's ``unbalancedForce()`` (mean / mean).

Writes ``validation/results/peer_study{,_quick}.{md,json,png}``; work files under
``validation/work/peer_study/``. Run with Debian's interpreter, niced on a shared machine:

    nice -n 10 /usr/bin/python3 validation/peer_study.py [--quick] [--mesh 2x2] [--steps 10] [--workers 1]

Needs ``python3-escript`` (``apt-get install python3-escript``; a validation-only dependency):
without it the script says so and exits with status 2. ``compare()`` is what
``validation/bench_fe2.py`` calls for its measured ratio.
"""
import argparse
import json
import math
import os
import shutil
import subprocess
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import _common as C  # noqa: E402

DRIVER = os.path.join(C.HERE, "peer", "femxdem_driver.py")
ESCRIPT_ROOT = "/usr/lib/python3-escript"   # Debian's python3-escript
KN, POISSON, FRICTION_RAD = 3.0e6, 0.8, 0.5  # the cells' contact law (see the docstring)
SIGMA3 = 1.0e5
THICKNESS = 0.1                             # the peer's cell depth [m]


def peer_env():
    """Environment for the peer's process (what run-escript3 sets), or None without escript."""
    env = dict(os.environ)
    if os.path.isdir(os.path.join(ESCRIPT_ROOT, "esys", "escript")):
        env["PYTHONPATH"] = ESCRIPT_ROOT + (":" + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
        env["LD_LIBRARY_PATH"] = os.path.join(ESCRIPT_ROOT, "lib") + (":" + env["LD_LIBRARY_PATH"] if env.get("LD_LIBRARY_PATH") else "")
    else:
        import importlib.util

        if importlib.util.find_spec("esys") is None:
            return None
    env.setdefault("OMP_NUM_THREADS", "1")
    return env


def peer_available():
    return peer_env() is not None


def _driver(args, env):
    cmd = ["/usr/bin/python3", DRIVER] + [str(a) for a in args]
    C.log("  $ " + " ".join(cmd))
    subprocess.run(cmd, env=env, check=True, stdout=subprocess.DEVNULL)


def prepare_rve(work, env):
    """The peer's RVE (prepareRVE.py's recipe, constant kn), made once: ``(path, info)``."""
    d = os.path.join(work, f"rve_kn{KN:g}")
    path, info = os.path.join(d, "0.yade.gz"), os.path.join(d, "prepare.json")
    if not (os.path.exists(path) and os.path.exists(info)):
        C.log("preparing the peer's RVE (examples/FEMxDEM/prepareRVE.py's recipe) ...")
        _driver(["prepare", "--out", path, "--json", info, "--kn", KN, "--poisson", POISSON,
                 "--friction", FRICTION_RAD], env)
    return path, C.read_json(info)


def rve_cell(path):
    """The peer's RVE as our :class:`~yade_fe2.cell.Cell` (same disks, contacts and forces)."""
    from yade_fe2.cell import Material
    from yade_fe2.yadeio import import_scene

    mat = Material(kn=KN, kt=POISSON * KN, friction_deg=math.degrees(FRICTION_RAD), thickness=THICKNESS)
    return import_scene(path, material=mat)


def run_peer(work, rve, mesh, steps, workers, env):
    d = os.path.join(work, f"peer_{mesh}_{steps}_w{workers}")
    os.makedirs(d, exist_ok=True)
    shutil.copy(rve, os.path.join(d, "0.yade.gz"))
    out = os.path.join(d, "peer.json")
    C.log(f"peer (YADE FEMxDEM): {mesh} Q8, {steps} steps, {workers} process(es) ...")
    t0 = time.perf_counter()
    _driver(["run", "--workdir", d, "--json", out, "--mesh", mesh, "--steps", steps, "--processes", workers,
             "--kn", KN, "--poisson", POISSON, "--friction", FRICTION_RAD, "--sigma3", SIGMA3, "--check-initial"], env)
    res = C.read_json(out)
    res["process_time"] = time.perf_counter() - t0
    return res


def run_ours(work, cell, mesh, steps, workers):
    from yade_fe2.curves import read_curve
    from yade_fe2.fe2 import run_biaxial
    from yade_fe2.fe2.biaxial import GemFactory, biaxial_model, BiaxialCase
    from yade_fe2.cell import Cell
    from yade_fe2.gem import equilibrium_residual

    out = os.path.join(work, f"ours_{mesh}_{steps}_w{workers}")
    if os.path.isdir(out):
        shutil.rmtree(out)
    factory = GemFactory(SIGMA3, grains=cell.n_grains, seed=0, friction_deg=math.degrees(FRICTION_RAD))
    factory.cell = cell  # the peer's RVE, consolidated by GEM to -σ3 I in each process
    points = biaxial_model(BiaxialCase(sigma3=SIGMA3, axial_strain=1e-3 * steps, steps=steps, mesh=mesh,
                                       element="q4", smooth=True))[0].n_points
    C.log(f"ours (GEM FE²): {mesh} Q4 = {points} cells, {steps} steps, {workers} worker(s) ...")
    t0 = time.perf_counter()
    summary = run_biaxial(out, factory=factory, sigma3=SIGMA3, axial_strain=1e-3 * steps, steps=steps, mesh=mesh,
                          element="q4", smooth=True, tol=1e-6, mode="processes" if workers > 1 else "serial",
                          workers=workers, vtk=False, hdf5=False, plots=False, save_cells=list(range(points)),
                          progress=lambda k, n, rec: C.log(f"  ours step {k}/{n}: {rec['iterations']} Newton iterations, "
                                                           f"{rec['wall_time']:.1f} s"))
    total = time.perf_counter() - t0
    curve = read_curve(os.path.join(out, "curve.csv"))
    wall = curve["wall_time"]
    rows = []
    for k in range(steps + 1):
        res = [equilibrium_residual(Cell.load(os.path.join(out, "cells", f"point_{p:05d}_step_{k:04d}.npz")))
               for p in range(points)] if k > 0 else []
        rows.append({"step": k, "eyy": float(curve["eyy"][k]), "syy": float(curve["syy"][k]), "q": float(curve["q"][k]),
                     "ev": float(curve["ev"][k]), "iterations": int(curve["iterations"][k]),
                     "residual": float(curve["residual"][k]),
                     "wall_time": float(wall[k] - wall[k - 1]) if k else 0.0, "cells_rel_unbalanced": res})
    return {"mesh": mesh, "points": points, "element": "Q4, 2x2 Gauss", "workers": workers, "tol_macro": 1e-6,
            "tol_cell": 1e-8, "setup_time": total - float(wall[-1]), "total_time": total, "rows": rows,
            "summary": summary, "build": C.solver_key()}


def compare(mesh="1x2", steps=3, workers=1, work=None):
    """Both codes on the reduced problem, in this run. Returns the result dict (see main)."""
    env = peer_env()
    if env is None:
        raise RuntimeError("python3-escript is not installed (apt-get install python3-escript)")
    work = work or os.path.join(C.WORK, "peer_study")
    os.makedirs(work, exist_ok=True)
    rve, rve_info = prepare_rve(work, env)
    cell = rve_cell(rve)
    load = os.getloadavg()
    started = C.machine()["date"]
    peer = run_peer(work, rve, mesh, steps, workers, env)
    ours = run_ours(work, cell, mesh, steps, workers)
    res = summarize(peer, ours, rve_info, cell, mesh, steps, workers, load)
    res["machine"]["started"] = started
    res["load_average_at_end"] = list(os.getloadavg())
    return res


def summarize(peer, ours, rve_info, cell, mesh, steps, workers, load):
    from yade_fe2.gem import equilibrium_residual

    pr, orows = peer["rows"], ours["rows"]
    peer_steps = [r["wall_time"] for r in pr[1:]]
    our_steps = [r["wall_time"] for r in orows[1:]]
    peer_step, our_step = float(np.mean(peer_steps)), float(np.mean(our_steps))
    per_step = []
    for p, o in zip(pr, orows):
        cells = list(p["cells"].values())
        q_peer = -p["syy_top"] - SIGMA3
        row = {"step": p["step"], "axial_strain": -p["eyy"],
               "peer_syy": p["syy_top"], "ours_syy": o["syy"], "peer_q": q_peer, "ours_q": o["q"],
               "peer_ev": p.get("ev", 0.0), "ours_ev": o["ev"],
               "peer_iterations": p["iterations"], "ours_iterations": o["iterations"],
               "peer_dem_calls": p.get("dem_calls"), "peer_errors": p["errors"], "ours_residual": o["residual"],
               "peer_wall": p["wall_time"], "ours_wall": o["wall_time"],
               "peer_cells_rel_unbalanced_max": max((c["rel_unbalanced_ours"] for c in cells), default=None),
               "peer_cells_rel_unbalanced_min": min((c["rel_unbalanced_ours"] for c in cells), default=None),
               "peer_cells_yade_unbalanced_max": max((c["yade_unbalancedForce"] for c in cells), default=None),
               "peer_cells_yade_unbalanced_min": min((c["yade_unbalancedForce"] for c in cells), default=None),
               "peer_cells_sxy_abs_max": max((abs(c["stress_stored"][2]) for c in cells), default=None),
               "ours_cells_rel_unbalanced_max": max(o["cells_rel_unbalanced"], default=None),
               "q_rel_diff": (q_peer - o["q"]) / o["q"] if p["step"] and o["q"] else None}
        per_step.append(row)
    peer_calls = sum(r.get("dem_calls") or 0 for r in pr[1:]) * peer["points"]
    our_iters = sum(r["iterations"] for r in orows[1:])
    return {
        "problem": {"mesh": mesh, "points": peer["points"], "steps": steps, "strain_per_step": 1e-3, "sigma3": SIGMA3,
                    "smooth_platens": True, "specimen_m": [0.05, 0.1], "workers": workers,
                    "cell": {"grains": cell.n_grains, "contacts": len(cell.contacts), "radii_mm": [1e3 * float(cell.radii.min()), 1e3 * float(cell.radii.max())],
                             "side_m": float(math.sqrt(cell.area)), "kn": KN, "ks": POISSON * KN, "friction_rad": FRICTION_RAD,
                             "thickness_m": THICKNESS, "rel_unbalanced_as_prepared": equilibrium_residual(cell), "prepare": rve_info}},
        "peer": {"element": peer["element"], "rtol": peer["rtol"], "setup_time": peer["setup_time"],
                 "step_times": peer_steps, "step_time": peer_step, "dem_calls": peer_calls,
                 "time_per_cell_call": sum(peer_steps) * workers / peer_calls if peer_calls else None},
        "ours": {"element": ours["element"], "setup_time": ours["setup_time"], "step_times": our_steps, "step_time": our_step,
                 "cell_solves": our_iters * ours["points"],
                 "time_per_cell_solve": sum(our_steps) * workers / (our_iters * ours["points"]) if our_iters else None,
                 "build": ours["build"]},
        "ratio_peer_over_ours": peer_step / our_step,
        "steps": per_step,
        "load_average_at_start": list(load),
        "machine": C.machine(),
    }


def report_md(res, quick):
    P, p, o = res["problem"], res["peer"], res["ours"]
    c = P["cell"]
    s = res["steps"]
    fm = lambda x, f=".3g": C.fmt(x, f) if x is not None else "—"  # noqa: E731
    rows = [[r["step"], f"{abs(100 * r['axial_strain']):.1f}",
             f"{r['peer_wall']:.2f}", f"{r['ours_wall']:.2f}",
             r["peer_iterations"] if r["peer_iterations"] is not None else "—", r["ours_iterations"],
             " ".join(f"{e:.2g}" for e in r["peer_errors"]) or "—", fm(r["ours_residual"], ".2g"),
             f"{r['peer_q'] / 1e3 + 0.0:.1f}", f"{r['ours_q'] / 1e3 + 0.0:.1f}", fm(100 * r["q_rel_diff"], "+.1f") if r["q_rel_diff"] is not None else "—",
             f"{100 * r['peer_ev']:.3f}", f"{100 * r['ours_ev']:.3f}",
             f"{fm(r['peer_cells_rel_unbalanced_min'], '.2g')}–{fm(r['peer_cells_rel_unbalanced_max'], '.2g')}",
             f"{fm(r['peer_cells_yade_unbalanced_min'], '.2g')}–{fm(r['peer_cells_yade_unbalanced_max'], '.2g')}",
             fm(r["ours_cells_rel_unbalanced_max"], ".2g")] for r in s]
    header = ["step", "ε_y %", "peer s", "ours s", "peer its", "ours its", "peer ‖du‖/‖u‖ per it", "ours residual",
              "peer q kPa", "ours q kPa", "Δq %", "peer ε_v %", "ours ε_v %",
              "peer cells rel. unbalanced (min–max)", "peer cells YADE unbalancedForce", "ours cells rel. unbalanced (max)"]
    name = "peer_study_quick" if quick else "peer_study"
    m = res["machine"]
    lines = [
        f"# Peer comparison{' (quick)' if quick else ''}: YADE FEMxDEM and ours on the same reduced problem", "",
        f"`{res.get('command', '')}` — {m.get('started', m['date'])}, {m['cores']} cores, load average "
        f"{' / '.join(f'{x:.2f}' for x in res['load_average_at_start'])} at the start"
        + (f" and {' / '.join(f'{x:.2f}' for x in res['load_average_at_end'])} at the end" if "load_average_at_end" in res else "")
        + " (1/5/15 min), "
        f"GEM build {o['build']}, wall time {res.get('wall_time', float('nan')):.0f} s.", "",
        f"Problem: biaxialSmooth reduced — 50 mm × 100 mm, smooth platens, σ3 = {P['sigma3'] / 1e3:g} kPa, "
        f"Δε = 1e-3 per step, {P['steps']} steps, mesh {P['mesh']} = {P['points']} cells "
        f"(peer: {p['element']}; ours: {o['element']}), {P['workers']} process(es) each. "
        f"Cell at every point: the peer's prepareRVE.py recipe, {c['grains']} disks of radius "
        f"{c['radii_mm'][0]:.2f}–{c['radii_mm'][1]:.2f} mm, cell side {1e3 * c['side_m']:.0f} mm, {c['contacts']} contacts, "
        f"constant kn = {c['kn']:g} N/m, ks = {c['ks']:g} N/m, friction 0.5 rad, depth {c['thickness_m']} m; "
        f"the same scene file read by the peer and imported by ours (relative unbalanced force as the peer saved it: "
        f"{c['rel_unbalanced_as_prepared']:.2g}; ours re-equilibrates it to 1e-8 at 0.1 MPa).", "",
        C.md_table(["quantity", "peer (YADE FEMxDEM)", "ours (GEM FE²)"], [
            ["wall time per load step (mean)", f"{p['step_time']:.2f} s", f"{o['step_time']:.2f} s"],
            ["wall time per load step (median)", f"{np.median(p['step_times']):.2f} s", f"{np.median(o['step_times']):.2f} s"],
            ["step times", " ".join(f"{x:.2f}" for x in p["step_times"]), " ".join(f"{x:.2f}" for x in o["step_times"])],
            ["set-up (cells loaded / consolidated, pool)", f"{p['setup_time']:.1f} s", f"{o['setup_time']:.1f} s"],
            ["cell calls (DEM runs / GEM solves)", p["dem_calls"], o["cell_solves"]],
            ["time per cell call (process-seconds)", f"{1e3 * p['time_per_cell_call']:.0f} ms", f"{1e3 * o['time_per_cell_solve']:.0f} ms"],
            ["macro convergence test", f"‖du‖/‖u‖ < {p['rtol']:g} (modified Newton, affine contact tangent)",
             "force residual < 1e-6 (full Newton, condensed tangent)"],
            ["cell equilibrium when the stress is read (max over cells and steps, max-|net force or moment/r| / mean contact force)",
             fm(max(r["peer_cells_rel_unbalanced_max"] for r in s[1:]), ".2g"), fm(max(r["ours_cells_rel_unbalanced_max"] for r in s[1:]), ".2g")],
            ["peer cells, YADE unbalancedForce() (mean / mean), range over cells and steps",
             f"{fm(min(r['peer_cells_yade_unbalanced_min'] for r in s[1:]), '.2g')}–{fm(max(r['peer_cells_yade_unbalanced_max'] for r in s[1:]), '.2g')}", "—"],
            ["**ratio peer / ours, wall time per step**", f"**{res['ratio_peer_over_ours']:.2f}**", "(> 1: ours faster)"],
        ]), "",
        curve_note(s), "",
        "Per step:", "",
        C.md_table(header, rows), "",
        "The peer's iterations are its while-loop count (one escript solve each; DEM calls = 1 + updates); its "
        "‖du‖/‖u‖ list is per iteration. q = −σ_y − σ3 with σ_y from the top traction (the peer: biaxialSmooth's "
        "projected-stress traction integral; ours: the top reactions). ε_v = 1 − A/A0 (contraction positive).", "",
        f"![curves]({name}.png)", "",
    ]
    return "\n".join(lines)


def curve_note(s):
    """One sentence: how far the peer's curve is from ours (generated from the per-step table)."""
    st = [r for r in s[1:] if r["q_rel_diff"] is not None]
    k = max(st, key=lambda r: abs(r["q_rel_diff"]))
    dev = max(abs(r["peer_ev"] - r["ours_ev"]) for r in s[1:])
    slow = max(s[1:], key=lambda r: r["ours_wall"])
    return (f"Curves: the peer's deviator differs from ours by at most {100 * abs(k['q_rel_diff']):.1f} % of ours "
            f"(step {k['step']}, ε_y = {100 * k['axial_strain']:.1f} %), its ε_v by at most {100 * dev:.3f} % (absolute). "
            f"The peer's Newton iterations go from {s[1]['peer_iterations']} to {max(r['peer_iterations'] for r in s[1:])} "
            f"per step, ours stay at {min(r['ours_iterations'] for r in s[1:])}–{max(r['ours_iterations'] for r in s[1:])}; "
            f"our slowest step is step {slow['step']} ({slow['ours_wall']:.1f} s against the peer's {slow['peer_wall']:.1f} s).")


def plot(res, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    s = res["steps"]
    e = [100 * r["axial_strain"] for r in s]
    fig, (a1, a2, a3) = plt.subplots(3, 1, figsize=(6, 9), sharex=True)
    a1.plot(e, [r["peer_q"] / 1e3 for r in s], "o-", label="peer: YADE FEMxDEM (dynamic DEM cells)")
    a1.plot(e, [r["ours_q"] / 1e3 for r in s], "s-", label="ours: GEM FE² (static cells)")
    a1.set_ylabel("deviator q [kPa]")
    a1.legend(fontsize=8)
    a2.plot(e, [100 * r["peer_ev"] for r in s], "o-")
    a2.plot(e, [100 * r["ours_ev"] for r in s], "s-")
    a2.set_ylabel("ε_v = 1 − A/A0 [%]")
    a3.semilogy(e[1:], [r["peer_cells_rel_unbalanced_max"] for r in s[1:]], "o-", color="C0", label="peer, max over cells")
    a3.semilogy(e[1:], [r["peer_cells_yade_unbalanced_max"] for r in s[1:]], "o--", color="C0", mfc="none",
                label="peer, YADE unbalancedForce (mean/mean), max over cells")
    a3.semilogy(e[1:], [max(r["ours_cells_rel_unbalanced_max"], 1e-16) for r in s[1:]], "s-", color="C1", label="ours, max over cells")
    a3.set_ylabel("cell unbalanced force / mean contact force")
    a3.set_xlabel("axial strain ε_y [%]")
    a3.legend(fontsize=8)
    for a in (a1, a2, a3):
        a.grid(alpha=0.3)
    fig.suptitle(f"{res['problem']['mesh']} mesh, {res['problem']['points']} cells of {res['problem']['cell']['grains']} disks; "
                 f"step time peer {res['peer']['step_time']:.2f} s, ours {res['ours']['step_time']:.2f} s", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="1x2 mesh, 3 steps")
    ap.add_argument("--mesh", default=None, help="default 2x2 (quick 1x2)")
    ap.add_argument("--steps", type=int, default=None, help="default 10 (quick 3)")
    ap.add_argument("--workers", type=int, default=1, help="processes for each code (1: serial)")
    args = ap.parse_args(argv)
    mesh = args.mesh or ("1x2" if args.quick else "2x2")
    steps = args.steps or (3 if args.quick else 10)
    if not peer_available():
        C.log("python3-escript is not installed (apt-get install -y python3-escript): the peer cannot run")
        return 2
    t0 = time.perf_counter()
    res = compare(mesh, steps, args.workers)
    name = "peer_study_quick" if args.quick else "peer_study"
    res["wall_time"] = time.perf_counter() - t0
    res["command"] = "nice -n 10 /usr/bin/python3 validation/peer_study.py " + " ".join(argv if argv is not None else sys.argv[1:])
    os.makedirs(C.RESULTS, exist_ok=True)
    plot(res, os.path.join(C.RESULTS, name + ".png"))
    md = report_md(res, args.quick)
    with open(os.path.join(C.RESULTS, name + ".md"), "w") as f:
        f.write(md)
    C.write_json_atomic(res, os.path.join(C.RESULTS, name + ".json"))
    print(md)
    return 0


if __name__ == "__main__":
    sys.exit(main())

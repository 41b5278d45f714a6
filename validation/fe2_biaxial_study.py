"""FE² biaxial tests at σ3 = 0.2, 0.3, 0.4 MPa (paper §5, Figs. 16–19) and the Mohr–Coulomb fit.

Each pressure is one ``yade_fe2.fe2.run_biaxial`` run (rough platens, one GEM cell packed at σ3
copied to every Gauss point), resumable: a stopped study continues where it was. Writes to
``validation/results/fe2_biaxial_<mesh>_<grains>g_phi<φ>/`` (or ``fe2_biaxial_quick_phi<φ>``): ``table.md`` / ``table.json`` (peak deviator, axial
strain at peak, dilatancy, the fitted c' and φ' beside the paper's 0.0486 MPa and 32.3°),
``curves.png`` (deviator and volumetric strain against axial strain, Fig. 16), ``mohr.png``
(Fig. 18) and ``micro_*.png`` (force chains and velocities of the centre cell early and at the
end, Figs. 19–22); the table also gives where the cells' tangents first admit a shear band (loss
of ellipticity, each run's ``localization.csv``). The full mode's mesh is coarser than the paper's (see ``--mesh``).

    /usr/bin/python3 validation/fe2_biaxial_study.py [--quick]
"""
import argparse
import math
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import _common as C  # noqa: E402

PAPER = {25.0: {"c": 0.0486e6, "phi": 32.3}, 15.0: {"c": None, "phi": 27.2}}  # c' for φ = 15° not quoted


def mohr_coulomb(s3, s1):
    """Least-squares Mohr–Coulomb envelope of peak states (compression positive):
    σ1 = A + B σ3, sin φ' = (B − 1)/(B + 1), c' = A (1 − sin φ') / (2 cos φ')."""
    import numpy as np

    B, A = np.polyfit(np.asarray(s3, float), np.asarray(s1, float), 1)
    sphi = (B - 1) / (B + 1)
    phi = math.asin(sphi)
    return {"phi_deg": math.degrees(phi), "c": A * (1 - sphi) / (2 * math.cos(phi)), "A": A, "B": B}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="50-grain cells, 1x2 mesh, 2 %% in 8 steps")
    ap.add_argument("--mesh", default=None, help="elements NXxNY (default 2x4; quick 1x2)")
    ap.add_argument("--grains", type=int, default=None, help="grains per cell (default 200; quick 50)")
    ap.add_argument("--axial-strain", type=float, default=None, help="default 0.05 (quick 0.02)")
    ap.add_argument("--steps", type=int, default=None, help="default 25 (quick 8)")
    ap.add_argument("--friction", type=float, default=25.0, help="contact friction angle [deg] (default 25; the paper also 15)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--accept-tol", type=float, default=None,
                    help="accept stalled macro Newton iterates at or below this residual (run_biaxial's "
                         "accept_tol; off by default); results go to a folder suffixed _accept<tol>")
    ap.add_argument("--follow-tol", type=float, default=None,
                    help="largest residual of a stalled macro Newton iterate from which the cells follow "
                         "the iterates (run_biaxial's follow_tol; default: the solver's FOLLOW_TOL, 0: never); "
                         "another value puts the results in a folder suffixed _follow<tol>")
    args = ap.parse_args(argv)
    from yade_fe2.fe2.solver import FOLLOW_TOL, LAST_FOLLOW_TOL

    follow = FOLLOW_TOL if args.follow_tol is None else args.follow_tol or None
    q = args.quick
    mesh = args.mesh or ("1x2" if q else "2x4")
    grains = args.grains or (50 if q else 200)
    strain = args.axial_strain or (0.02 if q else 0.05)
    steps = args.steps or (8 if q else 25)
    name = ("fe2_biaxial_quick" if q else f"fe2_biaxial_{mesh}_{grains}g") + f"_phi{args.friction:g}"
    if args.accept_tol is not None:
        name += f"_accept{args.accept_tol:g}"
    if follow != FOLLOW_TOL:
        name += f"_follow{args.follow_tol:g}"
    work = os.path.join(C.WORK, f"{name}_{mesh}_{grains}_{strain:g}_{steps}")
    results = os.path.join(C.RESULTS, name)
    os.makedirs(results, exist_ok=True)

    import numpy as np

    from yade_fe2.cell import Cell
    from yade_fe2.fe2.biaxial import GemFactory
    from yade_fe2.microplots import plot_micro

    t0 = time.perf_counter()
    runs = {}
    for s3 in (2e5, 3e5, 4e5):
        out = os.path.join(work, f"s3_{s3 / 1e6:g}MPa")
        C.log(f"FE² biaxial σ3 = {s3 / 1e6:g} MPa: {mesh} Q4, {grains}-grain cells, {100 * strain:g} % in {steps} steps")
        mode = "processes" if args.workers > 1 else "serial"
        curve, failure = C.fe2_biaxial_run(out, GemFactory(s3, grains=grains, seed=1, friction_deg=args.friction),
                                           sigma3=s3, axial_strain=strain, steps=steps, mesh=mesh, mode=mode,
                                           workers=args.workers, plots=True, accept_tol=args.accept_tol,
                                           follow_tol=follow)
        k = int(np.argmax(curve["q"]))
        summary = {"peak_deviator": float(curve["q"][k]), "axial_strain_at_peak": float(-curve["eyy"][k]),
                   "peak_before_end": k < len(curve["q"]) - 1, "steps_done": len(curve["q"]) - 1,
                   "newton_iterations": int(np.sum(curve["iterations"])), "wall_time": float(curve["wall_time"][-1]),
                   "loose_steps": int(np.sum(np.asarray(curve["residual"])[1:] > 1e-6)),
                   "failure": failure}
        summary["followed_steps"], summary["last_followed_steps"] = C.fe2_followed_steps(out)
        summary["localization"] = C.fe2_localization(out, curve)
        summary["cells_apart"] = C.fe2_cells_apart(out, curve)
        summary["collapses"] = C.fe2_collapses(out)
        runs[s3] = {"summary": summary, "curve": curve, "out": out}

    C.plot_fe2_curves({f"σ3 = {s3 / 1e6:g} MPa": r["curve"] for s3, r in runs.items()}, os.path.join(results, "curves.png"))

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    s3s = np.array(list(runs))
    s1s = np.array([s3 + r["summary"]["peak_deviator"] for s3, r in runs.items()])
    fit = mohr_coulomb(s3s, s1s)
    fig, ax = plt.subplots(figsize=(7, 4))
    th = np.linspace(0, np.pi, 100)
    for s3, s1 in zip(s3s, s1s):
        ax.plot(((s1 + s3) / 2 + (s1 - s3) / 2 * np.cos(th)) / 1e6, (s1 - s3) / 2 * np.sin(th) / 1e6)
    x = np.linspace(0, s1s.max(), 10)
    ax.plot(x / 1e6, (fit["c"] + x * math.tan(math.radians(fit["phi_deg"]))) / 1e6, "k--",
            label=f"c' = {fit['c'] / 1e6:.4f} MPa, φ' = {fit['phi_deg']:.1f}°")
    ax.set_aspect("equal")
    ax.set_xlabel("σ [MPa]")
    ax.set_ylabel("τ [MPa]")
    ax.legend()
    fig.tight_layout()
    fig.savefig(os.path.join(results, "mohr.png"), dpi=110)
    plt.close(fig)

    micro = {}
    for s3, r in runs.items():
        cells = sorted(os.listdir(os.path.join(r["out"], "cells")))
        if len(cells) >= 3:
            load = lambda f: Cell.load(os.path.join(r["out"], "cells", f))  # noqa: E731
            for label, (a, b) in (("early", cells[:2]), ("end", cells[-2:])):
                path = os.path.join(results, f"micro_{s3 / 1e6:g}MPa_{label}.png")
                micro[f"{s3 / 1e6:g} MPa {label}"] = plot_micro(load(a), load(b), path, title=f"σ3 = {s3 / 1e6:g} MPa: {a} -> {b}")

    tan_ratio = math.tan(math.radians(fit["phi_deg"])) / math.tan(math.radians(args.friction))
    paper = PAPER.get(args.friction, {"c": None, "phi": None})
    num = lambda v, f: "n/a" if v is None else f.format(v)  # noqa: E731
    rows = [[f"{s3 / 1e6:g}", f"{r['summary']['peak_deviator'] / 1e6:.4f}", f"{100 * r['summary']['axial_strain_at_peak']:.2f}",
             f"{100 * float(np.max(r['curve']['ev'])):.3f}", f"{100 * float(r['curve']['ev'][-1]):.3f}",
             f"{r['summary']['steps_done']} / {steps}", r["summary"]["newton_iterations"], f"{r['summary']['wall_time']:.0f}",
             f"{r['summary']['followed_steps']} ({r['summary']['last_followed_steps']})",
             C.fe2_localization_cell(r["summary"]["localization"]), C.fe2_cells_apart_cell(r["summary"]["cells_apart"]),
             C.fe2_collapses_cell(r["summary"]["collapses"])]
            + ([r["summary"]["loose_steps"]] if args.accept_tol is not None else [])
            for s3, r in runs.items()]
    lines = [f"# FE² biaxial tests{' (quick)' if q else ''}: σ3 = 0.2, 0.3, 0.4 MPa", "",
             f"{mesh} Q4 mesh, rough platens, one {grains}-grain GEM cell (seed 1, packed at σ3) copied to every Gauss "
             f"point, φ = {args.friction:g}°, {100 * strain:g} % axial strain in {steps} steps, cells to 1e-8, macro residual 1e-6 "
             + (f"(where Newton stalls at or below {follow:g}, or {max(follow, LAST_FOLLOW_TOL):g} at the smallest "
                "sub-step, the cells follow its iterates: the 'followed steps' column, attempts rolled back included, in "
                "brackets those at the smallest sub-step)" if follow else "(the cells never follow the Newton iterates)")
             + ("" if args.accept_tol is None else f" (a stalled iterate accepted at <= {args.accept_tol:g}: "
                "the 'loose steps' column)") + ", "
             f"{args.workers} worker processes; "
             f"{C.fe2_builds_text({f'{s3 / 1e6:g} MPa': r['out'] for s3, r in runs.items()})}; "
             f"{time.strftime('%Y-%m-%d %H:%M')}, "
             f"{os.cpu_count()} cores; {C.runs_time_text([r['summary']['wall_time'] for r in runs.values()], t0)}. "
             "The paper uses a finer mesh and 200-grain cells.", "",
             C.md_table(["σ3 [MPa]", "peak q [MPa]", "at ε_y [%]", "max contraction ε_v [%]", "final ε_v [%]",
                         "steps done", "Newton iterations", "wall [s]", "followed steps",
                         "first loss of ellipticity at ε_y [%] (band angle; share of the specimen lost: max, end)",
                         "cells come apart: most at a step", "collapsed cells followed: sub-steps (points)"]
                        + (["loose steps"] if args.accept_tol is not None else []), rows), "",
             *[f"- σ3 = {s3 / 1e6:g} MPa stopped: {r['summary']['failure']}" for s3, r in runs.items()
               if r["summary"]["failure"]], "",
             "Mohr–Coulomb envelope of the peak states (least squares over the three circles):", "",
             C.md_table(["quantity", "ours", "paper", "difference"], [
                 ["c' [MPa]", f"{fit['c'] / 1e6:.4f}", num(paper["c"] and paper["c"] / 1e6, "{:.4f}"),
                  num(paper["c"] and (fit["c"] - paper["c"]) / 1e6, "{:+.4f}")],
                 ["φ' [°]", f"{fit['phi_deg']:.1f}", num(paper["phi"], "{:.1f}"),
                  num(paper["phi"] and fit["phi_deg"] - paper["phi"], "{:+.1f}")],
                 ["tan φ' / tan φ", f"{tan_ratio:.3f}",
                  num(paper["phi"] and math.tan(math.radians(paper["phi"])) / math.tan(math.radians(args.friction)), "{:.2f}")
                  + " (Caquot π/2 = 1.571)", ""],
             ]), "",
             "A peak at the last step done means the test ended before the peak: its q and the fit are lower "
             "bounds. " + ("Every peak here lies before the last step done." if all(r["summary"]["peak_before_end"] for r in runs.values())
                           else "Some peaks are at the last step done (lower bounds)."), "",
             "Loss of ellipticity: the first step where a Gauss point's cell tangent admits a shear band "
             "(yade_fe2.localization; the run's localization.csv), the volume-weighted mean band angle of those "
             "points to the σ3 direction, and the share of the specimen whose cells admit one (largest over the "
             "run, and at the end). 'not logged': a run made before the log existed.", "",
             "Cells come apart: Gauss points whose cell has no load-bearing contact left (a zero stress and "
             "tangent, yade_fe2.fe2.solver.no_stiffness, from the run's results.h5): where the macro strain "
             "expands a cell past its loosest packing, as it does in a dilating band of elements; the most at "
             "one step, the steps with any and the first.", "",
             "Collapsed cells followed: sub-steps where Newton stalled at the smallest sub-step because a cell "
             "collapsed (its stress jumped by more than 0.1 of its pressure beyond its tangent's prediction), so "
             "the cells followed the iterates (yade_fe2.fe2.solver.Solver, collapse_jump), and the Gauss points "
             "of those cells; 'none' also for runs made before the rule.", "",
             "Figures: curves.png (Fig. 16), mohr.png (Fig. 18), micro_*.png (Figs. 19–22, centre cell, "
             "first and last step), and each run's mesh.png / gamma_max.png (Fig. 17) in its output folder.", ""]
    with open(os.path.join(results, "table.md"), "w") as f:
        f.write("\n".join(lines))
    C.write_json({"fit": fit, "runs": {str(s3): r["summary"] for s3, r in runs.items()}, "micro": micro},
                 os.path.join(results, "table.json"))
    for s3, r in runs.items():
        for png in ("gamma_max.png", "mesh.png"):
            src = os.path.join(r["out"], png)
            if os.path.exists(src):
                import shutil

                shutil.copy(src, os.path.join(results, f"{png[:-4]}_{s3 / 1e6:g}MPa.png"))
    print("\n".join(lines))


if __name__ == "__main__":
    main()

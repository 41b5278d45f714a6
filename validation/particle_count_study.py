#!/usr/bin/python3
"""Cell size (paper §4, Figs. 8–12): GEM drained biaxial tests of the structure study's cells.

    /usr/bin/python3 validation/particle_count_study.py [--quick] [--ns ...] [--seeds ...] [--out DIR]

Every cell of structure_study.py (N = 50 … 1600, seeds 1–5; quick: N = 50, 100, 200, seeds 1–2;
the same cached packings) is tested by GEM (:func:`yade_fe2.elementtests.biaxial`, σ3 = 0.2 MPa,
tol 1e-8) to 1.6 % axial strain in 21 steps (5 steps inside the 0.025 % modulus window, then
0.1 % steps). On these cells the maximum shear strain γmax = ε1 − ε3 reaches 2 % at about 1.2 %
axial strain (the lateral strain is dilative), so 1.6 % is "a bit beyond γmax = 2 %"; a cell
that does not reach it is reported. Figures per cell: E and ν (plane-strain isotropic, initial
slope), σ1/σ3 at γmax = 2 % (interpolated in γmax). Per N: mean, coefficient of variation, the
mean relative error |x − x̄_ref| / x̄_ref over the cells and the bias (x̄_N − x̄_ref) / x̄_ref
against the mean of the largest N with at least two values of that quantity (the paper's 1600).
Since many GEM tests stop before γmax = 2 %, σ1/σ3 at γmax = 1 % is given as well.

Step-size check: the 200-grain cell of seed 1 is also run with half the step (0.05 %); the
change of σ1/σ3 at γmax = 2 % is stated in the table (the study needs < 0.5 %).

A GEM failure (:class:`yade_fe2.errors.ConvergenceError`) is kept in the table with its step
and message; its E, ν count if the failure is after the modulus window, its ratio if after
γmax = 2 %. A test still running after ``--max-test-time`` (120 s) of GEM is stopped after its
current step and reported the same way ("STOPPED (time cap)"): on this machine some cells need
minutes per 0.1 % step (thousands of Newton iterations), which the study's budget cannot pay
for 30 cells. Tests resume from checkpoints in validation/work/pcs_<solver build>/ and finished
tests are cached there (``--fresh`` recomputes).

Outputs in validation/results/particle_count_study[_quick]/: ``cells.json``, ``table.md``,
``curves_N<largest>.png`` (Fig. 8), ``errors.png`` (Figs. 9–12), CSV curves of the largest N.
"""
import argparse
import os
import shutil
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import _common as C  # noqa: E402

GAMMA = 0.02
SIGMA3 = 2e5
AXIAL = 0.016
STEPS = 21
PAPER = {  # §4, Figs. 9-12: (mean error, CoV) in words
    "young": "error ≈ 15 % at N = 50, < 10 % for N ≥ 200; CoV ≈ 5 % at N = 50, falling with N",
    "poisson": "error < 10 % for all N; CoV ≈ 15 % for N ≤ 200, ≈ 10 % for N ≥ 400",
    "ratio": "error ≤ 1 % except N = 100; CoV ≤ 5 % for N ≥ 200",
}
QUANT = (("young", "E"), ("poisson", "ν"), ("ratio", "σ1/σ3 at γmax 2 %"), ("ratio1", "σ1/σ3 at γmax 1 %"),
         ("young_tangent", "E (initial tangent)"), ("poisson_tangent", "ν (initial tangent)"))


def parse(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true",
                    help="N = 50, 100, 200 and seeds 1, 2, no half-step check, 30 s per test at most")
    ap.add_argument("--ns", type=C.parse_ints)
    ap.add_argument("--seeds", type=C.parse_ints)
    ap.add_argument("--axial-strain", type=float, default=AXIAL)
    ap.add_argument("--steps", type=int, default=STEPS)
    ap.add_argument("--tol", type=float, default=1e-8)
    ap.add_argument("--no-step-check", action="store_true", help="skip the half-step run")
    ap.add_argument("--max-test-time", type=float,
                    help="stop a test after this many seconds of GEM [s] and keep its rows (reported); "
                         "default 120, quick 30")
    ap.add_argument("--fresh", action="store_true")
    ap.add_argument("--one", help=argparse.SUPPRESS)   # internal: N,SEED,STEPS of one test, in this process
    ap.add_argument("--solver", help="git commit of the solver (default $VALIDATION_SOLVER or HEAD, built "
                    "privately under validation/work/; 'worktree': the working tree as it is)")
    ap.add_argument("--out")
    args = ap.parse_args(argv)
    args.ns = args.ns or ((50, 100, 200) if args.quick else C.PAPER_NS)
    args.seeds = args.seeds or ((1, 2) if args.quick else C.PAPER_SEEDS)
    args.max_test_time = args.max_test_time or (30.0 if args.quick else 120.0)
    args.no_step_check = args.no_step_check or args.quick
    args.out = args.out or os.path.join(C.RESULTS, "particle_count_study" + ("_quick" if args.quick else ""))
    return args


def ratio_at_gamma(curve, gamma=GAMMA):
    g = np.asarray(curve["gamma_max"], float)
    r = np.asarray(curve["stress_ratio"], float)
    if len(g) < 2 or g.max() < gamma:
        return float("nan")
    k = int(np.argmax(g >= gamma))      # first crossing (γmax grows monotonically pre-peak)
    return float(np.interp(gamma, g[k - 1:k + 1], r[k - 1:k + 1]))


class TimeCap(Exception):
    """Raised from the progress callback when a test exceeds --max-test-time."""


def run_cell(n, seed, args, work, steps=None, label=""):
    """One biaxial test; cached result dict (no curve arrays beyond what the report needs)."""
    from yade_fe2 import elementtests
    from yade_fe2.errors import ConvergenceError

    steps = steps or args.steps
    tag = f"n{n}_s{seed}_{args.axial_strain:g}_{steps}st_tol{args.tol:g}"
    path = os.path.join(work, tag + ".json")
    done = C.read_json(path)
    if done is not None:
        C.log(f"GEM N = {n} seed {seed}{label}: cached")
        return done
    if not args.one:
        # in a child process, killed if one step outlasts the cap (the cap is checked between steps)
        import subprocess

        cmd = [sys.executable, os.path.abspath(__file__), "--one", f"{n},{seed},{steps}", "--tol", repr(args.tol),
               "--axial-strain", repr(args.axial_strain), "--max-test-time", repr(args.max_test_time)]
        t0 = time.perf_counter()
        try:
            rc = subprocess.run(cmd, timeout=args.max_test_time + 60, check=False).returncode
        except subprocess.TimeoutExpired:
            rc = None
            C.log(f"  KILLED: N = {n} seed {seed}{label} still in one step after {time.perf_counter() - t0:.0f} s")
        done = C.read_json(path)
        if done is not None:
            return done
        if rc is not None:
            raise RuntimeError(f"the test process of N = {n} seed {seed} exited ({rc}) without a result in {path}")
        res = curve_so_far(os.path.join(work, tag, "gem_biaxial.csv"))
        n_rows = len(res["curve"]["eyy"])
        failure = {"step": n_rows, "where": "time cap",
                   "message": f"killed after {time.perf_counter() - t0:.0f} s in step {n_rows} (one step outlasted "
                              f"--max-test-time {args.max_test_time:g} s + 60 s)"}
        return summarize_run(n, seed, steps, args, res, failure, t0, path, label)
    cell = C.cached_cell(n, seed)

    t0 = time.perf_counter()

    def progress(row):
        if time.perf_counter() - t0 > args.max_test_time and row["step"] < row["total_steps"]:
            raise TimeCap(f"stopped after {time.perf_counter() - t0:.0f} s (--max-test-time {args.max_test_time:g} s) "
                          f"at step {row['step']} of {row['total_steps']}")
        if row["step"] and (row["step"] % 5 == 0 or row["step_time"] > 20):
            C.log(f"  N = {n} seed {seed}{label} step {row['step']}/{row['total_steps']}: "
                  f"-eyy {100 * -row['eyy']:.2f} %, γmax {100 * row['gamma_max']:.2f} %, R {row['stress_ratio']:.4f}, "
                  f"it {int(row['iterations'])}, {row['step_time']:.1f} s")

    C.log(f"GEM N = {n} seed {seed}{label}: {steps} steps to {100 * args.axial_strain:g} % ...")
    failure = None
    try:
        res = elementtests.biaxial(cell, args.axial_strain, steps, lateral_stress=SIGMA3,
                                   options={"tol": args.tol}, out=os.path.join(work, tag),
                                   progress=progress, resume=True)
    except ConvergenceError as exc:
        res = exc.result
        failure = {"step": exc.step, "where": exc.where, "message": str(exc)}
        C.log(f"  FAILED: {exc}")
    except TimeCap as exc:   # rows up to the stop are in the CSV (flushed per row)
        res = curve_so_far(os.path.join(work, tag, "gem_biaxial.csv"))
        failure = {"step": len(res["curve"]["eyy"]), "where": "time cap", "message": str(exc)}
        C.log(f"  STOPPED: {exc}")
    return summarize_run(n, seed, steps, args, res, failure, t0, path, label)


def curve_so_far(csv):
    from yade_fe2.curves import biaxial_summary, read_curve

    curve = read_curve(csv) if os.path.exists(csv) else {k: np.zeros(0) for k in
                                                         ("eyy", "exx", "gamma_max", "stress_ratio", "ev", "iterations", "step")}
    summ = biaxial_summary(curve) if len(curve["eyy"]) > 2 else {"young": float("nan"), "poisson": float("nan"),
                                                                  "peak_stress_ratio": float("nan")}
    return {"curve": curve, "summary": summ, "files": {"csv": csv}}


def summarize_run(n, seed, steps, args, res, failure, t0, path, label):
    curve = res["curve"]
    s = res["summary"]
    e_end = float(-curve["eyy"][-1]) if len(curve["eyy"]) else 0.0
    fit_ok = e_end >= 2.4e-4   # the modulus window (0.025 %) was completed
    out = {"N": n, "seed": seed, "steps": steps, "axial_strain": args.axial_strain, "tol": args.tol,
           "young": float(s["young"]) if fit_ok else float("nan"),
           "poisson": float(s["poisson"]) if fit_ok else float("nan"),
           "young_tangent": float(s.get("young_tangent", float("nan"))),
           "poisson_tangent": float(s.get("poisson_tangent", float("nan"))),
           "ratio": ratio_at_gamma(curve), "peak_ratio": float(s["peak_stress_ratio"]),
           "axial_at_gamma": float(np.interp(GAMMA, curve["gamma_max"], -np.asarray(curve["eyy"])))
           if len(curve["eyy"]) and max(curve["gamma_max"]) >= GAMMA else float("nan"),
           "end_axial": e_end, "end_gamma": float(curve["gamma_max"][-1]) if len(curve["eyy"]) else 0.0,
           "failure": failure, "wall_time": time.perf_counter() - t0,
           "iterations": float(np.sum(curve["iterations"])),
           "curve": {k: [float(x) for x in curve[k]] for k in ("eyy", "exx", "gamma_max", "stress_ratio", "ev")},
           "csv": res["files"].get("csv") if res.get("files") else None}
    C.log(f"  N = {n} seed {seed}{label}: E = {out['young'] / 1e6:.4g} MPa, ν = {out['poisson']:.4f}, "
          f"R(γ 2 %) = {out['ratio']:.4f}, {out['wall_time']:.1f} s")
    C.write_json_atomic(out, path)
    return out


def add_tangent(c, args, work):
    """The initial-tangent E, ν of a cached result that lacks them (consolidation + one tiny step)."""
    from yade_fe2 import elementtests
    from yade_fe2.errors import ConvergenceError

    if np.isfinite(c.get("young_tangent", float("nan"))):
        return c
    try:
        res = elementtests.biaxial(C.cached_cell(c["N"], c["seed"]), 1e-6, 1, lateral_stress=SIGMA3,
                                   options={"tol": args.tol})
    except ConvergenceError as exc:
        res = exc.result
    s = res["summary"]
    c["young_tangent"] = float(s.get("young_tangent", float("nan")))
    c["poisson_tangent"] = float(s.get("poisson_tangent", float("nan")))
    tag = f"n{c['N']}_s{c['seed']}_{c['axial_strain']:g}_{c['steps']}st_tol{c['tol']:g}"
    C.write_json_atomic(c, os.path.join(work, tag + ".json"))
    return c


def references(cells, ns):
    """Per quantity, the largest N with at least two cells that have a value of it."""
    refs = {}
    for q, _ in QUANT:
        refs[q] = next((n for n in sorted(ns, reverse=True)
                        if sum(np.isfinite(c[q]) for c in cells if c["N"] == n) >= 2), None)
    return refs


def curves_n(cells, ns):
    """The largest N with at least two cells past γmax = 1 % (the curves figure), else the largest N."""
    return next((n for n in sorted(ns, reverse=True)
                 if sum(c["end_gamma"] >= 0.01 for c in cells if c["N"] == n) >= 2), max(ns))


def statistics(cells, ns, refs):
    refm = {q: C.mean_std([c[q] for c in cells if c["N"] == refs[q]])[0] if refs[q] else float("nan")
            for q, _ in QUANT}
    stats = {}
    for n in ns:
        cs = [c for c in cells if c["N"] == n]
        st = {"cells": len(cs), "failed": sum(c["failure"] is not None for c in cs)}
        for q, _ in QUANT:
            v = np.array([c[q] for c in cs], float)
            v = v[np.isfinite(v)]
            m, sd = C.mean_std(v)
            st[q] = {"n": int(len(v)), "mean": m, "std": sd, "cov": sd / abs(m) if len(v) > 1 else float("nan"),
                     "error": float(np.mean(np.abs(v - refm[q]) / abs(refm[q]))) if len(v) else float("nan"),
                     "bias": (m - refm[q]) / abs(refm[q]) if len(v) else float("nan")}
        stats[n] = st
    return stats, refm


def pct(x):
    return C.fmt(100 * x, ".1f") if x is not None and np.isfinite(x) else "—"


def tables(cells, stats, ns, refs, step_check, args):
    out = []
    head = ["N", "cells (failed or stopped)"]
    for _, lab in QUANT:
        head += [f"{lab} mean", "error", "bias", "CoV"]
    rows = []
    for n in ns:
        st = stats[n]
        r = [n, f"{st['cells']} ({st['failed']})"]
        for q, _ in QUANT:
            s = st[q]
            mean = C.fmt(s["mean"] / 1e6, ".2f") + " MPa" if q.startswith("young") else C.fmt(s["mean"], ".4f")
            r += [f"{mean} [{s['n']}]", pct(s["error"]) + " %", pct(s["bias"]) + " %", pct(s["cov"]) + " %"]
        rows.append(r)
    out.append("Reference x̄_ref: the mean of the largest N with two or more values (the paper: N = 1600): "
               + ", ".join(f"{lab}: N = {refs[q]}" for q, lab in QUANT) + ". error = mean over the cells of "
               "|x − x̄_ref| / x̄_ref, bias = (x̄_N − x̄_ref) / x̄_ref, CoV = std / mean; [k] = cells with a value.\n")
    out.append(C.md_table(head, rows))
    out.append("\nPaper (Figs. 9–12): E " + PAPER["young"] + "; ν " + PAPER["poisson"] + "; σ1/σ3 " + PAPER["ratio"] + ".\n")
    out.append("### Every cell\n")
    rows = []
    for c in cells:
        f = c["failure"]
        status = "ok" if f is None else (f"{'STOPPED (time cap)' if f['where'] == 'time cap' else 'FAILED'} at step {f['step']} (after {100 * c['end_axial']:.3f} % axial, "
                                         f"γmax {100 * c['end_gamma']:.2f} %)")
        rows.append([c["N"], c["seed"], C.fmt(c["young"] / 1e6, ".2f"), C.fmt(c["poisson"], ".4f"),
                     C.fmt(c["young_tangent"] / 1e6, ".2f"), C.fmt(c["poisson_tangent"], ".4f"),
                     C.fmt(c["ratio"], ".4f"), C.fmt(c["ratio1"], ".4f"), C.fmt(100 * c["axial_at_gamma"], ".2f"), C.fmt(c["peak_ratio"], ".4f"),
                     f"{c['wall_time']:.1f}", status])
    out.append(C.md_table(["N", "seed", "E [MPa]", "ν", "E tangent", "ν tangent", "σ1/σ3 at γmax 2 %", "at γmax 1 %", "axial % at γmax 2 %",
                           f"max σ1/σ3 to {100 * args.axial_strain:g} %", "wall [s]", "status"], rows))
    if step_check:
        a, b = step_check
        d = (b["ratio"] - a["ratio"]) / a["ratio"]
        out.append(f"\nStep size: N = {a['N']} seed {a['seed']}: σ1/σ3 at γmax 2 % = {a['ratio']:.5f} with "
                   f"{a['steps']} steps, {b['ratio']:.5f} with {b['steps']} (half step): change {100 * d:+.3f} % "
                   f"({'<' if abs(d) < 0.005 else '>='} 0.5 %); E {100 * (b['young'] / a['young'] - 1):+.3f} %, "
                   f"ν {100 * (b['poisson'] / a['poisson'] - 1):+.3f} %.")
    return "\n".join(out)


def figures(cells, stats, ns, refs, cn, outdir):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 3.8))
    for c in (c for c in cells if c["N"] == cn):
        cv = c["curve"]
        e = -np.asarray(cv["eyy"]) * 100
        lab = f"seed {c['seed']}" + (" (failed)" if c["failure"] else "")
        a1.plot(e, cv["stress_ratio"], label=lab)
        a2.plot(e, np.asarray(cv["ev"]) * 100, label=lab)
    a1.set_xlabel("axial strain [%]"); a1.set_ylabel("σ1/σ3"); a1.legend(fontsize=7)
    a2.set_xlabel("axial strain [%]"); a2.set_ylabel("εv = 1 − V/V0 [%]")
    fig.suptitle(f"GEM drained biaxial, σ3 = 0.2 MPa, the {cn}-grain cells (paper Fig. 8: N = 1600; "
                 "a failed test ends where GEM stopped)", fontsize=9)
    fig.tight_layout()
    fig.savefig(os.path.join(outdir, f"curves_N{cn}.png"), dpi=120)
    plt.close(fig)

    fig, axes = plt.subplots(2, len(QUANT), figsize=(3.3 * len(QUANT), 6))
    for j, (q, lab) in enumerate(QUANT):
        for c in cells:
            if np.isfinite(c[q]):
                axes[0, j].plot(c["N"], c[q] / (1e6 if q.startswith("young") else 1), "o", ms=3, color="0.6")
        m = np.array([stats[n][q]["mean"] for n in ns]) / (1e6 if q.startswith("young") else 1)
        sd = np.array([stats[n][q]["std"] for n in ns]) / (1e6 if q.startswith("young") else 1)
        axes[0, j].errorbar(ns, m, yerr=np.nan_to_num(sd), fmt="s-", capsize=3)
        axes[0, j].set_ylabel(lab + (" [MPa]" if q.startswith("young") else ""))
        axes[1, j].plot(ns, [100 * stats[n][q]["error"] for n in ns], "o-", label="mean error vs ref")
        axes[1, j].plot(ns, [100 * stats[n][q]["cov"] for n in ns], "s--", label="CoV")
        axes[1, j].set_ylabel("%"); axes[1, j].legend(fontsize=7)
        for ax in axes[:, j]:
            ax.set_xscale("log"); ax.set_xticks(ns); ax.set_xticklabels([str(n) for n in ns]); ax.set_xlabel("N")
    fig.suptitle("Cell size: E, ν, σ1/σ3 at γmax = 2 % and 1 % (reference: mean of the largest N with values; "
                 "paper Figs. 9–12)", fontsize=9)
    fig.tight_layout()
    fig.savefig(os.path.join(outdir, "errors.png"), dpi=120)
    plt.close(fig)


def main(argv=None):
    args = parse(argv)
    C.pin_solver(args.solver)
    work = C.build_work_folder("pcs", args.fresh)
    if args.one:
        n, seed, steps = C.parse_ints(args.one)
        run_cell(n, seed, args, work, steps=steps)
        return None
    os.makedirs(args.out, exist_ok=True)
    t0 = time.perf_counter()
    cells = [run_cell(n, seed, args, work) for n in args.ns for seed in args.seeds]
    step_check = None
    if not args.no_step_check and 200 in args.ns and 1 in args.seeds:
        a = next(c for c in cells if c["N"] == 200 and c["seed"] == 1)
        b = run_cell(200, 1, args, work, steps=2 * args.steps - 5, label=" (half step)")
        step_check = (a, b)
    for c in cells:
        add_tangent(c, args, work)
        c["ratio1"] = ratio_at_gamma(c["curve"], 0.01)
    refs = references(cells, args.ns)
    cn = curves_n(cells, args.ns)
    stats, refm = statistics(cells, args.ns, refs)
    md = tables(cells, stats, args.ns, refs, step_check, args)
    with open(os.path.join(args.out, "table.md"), "w") as f:
        f.write(f"# Cell size: GEM drained biaxial at σ3 = 0.2 MPa\n\n{md}\n")
    figures(cells, stats, args.ns, refs, cn, args.out)
    for c in cells:
        if c["N"] == cn and c.get("csv") and os.path.exists(c["csv"]):
            shutil.copy(c["csv"], os.path.join(args.out, f"N{cn}_s{c['seed']}_gem.csv"))
    light = [{k: v for k, v in c.items() if k != "curve"} for c in cells]
    result = {"ns": list(args.ns), "seeds": list(args.seeds), "references": refs, "curves_n": cn, "reference_means": refm,
              "cells": light, "stats": {str(n): stats[n] for n in args.ns},
              "step_check": [{k: v for k, v in c.items() if k != "curve"} for c in step_check] if step_check else None,
              "axial_strain": args.axial_strain, "steps": args.steps, "tol": args.tol,
              "solver": C.solver_key()}
    return C.finish_study(result, os.path.join(args.out, "cells.json"), md, "particle_count_study.py", argv, t0)


if __name__ == "__main__":
    main()

"""Where the cell time of an FE² step goes: every cell trial of bench_fe2.py's reduced problem.

    /usr/bin/python3 validation/fe2_trial_profile.py [--quick | --path] [--mesh 2x4] [--steps 5] [--grains 400]
                                                     [--cell-option KEY=VALUE ...]

The reduced problem of ``bench_fe2.py`` (smooth platens, σ3 = 0.1 MPa, Δε = 1e-3 per step, one
400-grain cell, seed 1, at every point, cells to 1e-8, macro residual 1e-6), run in one process so
that every cell trial is timed where it runs. Each macro Newton iteration solves every cell from
its committed state (a *trial*); a point's trials within a step are classed by how far the
strain increment moved from the trial before:

- ``first``: the step's first trial (the macro tangent predictor), which starts from the cell's
  committed ``dU/dE`` times the increment (also a later one whose increment moved by more than
  half its norm, which the core starts afresh likewise);
- ``large correction``: a repeated trial whose increment moved by more than ``--split`` (2 %) of
  its norm, which starts from the trial before (``SolverOptions.predictor``);
- ``small correction``: one that moved by at most that (Newton's last corrections).

Per class and per step: trials, wall time, Newton and pseudo-transient iterations, relaxation
steps, reused-factorization iterations. The ``--split`` default sits in the gap between the
two sizes of correction seen on this problem (the table's "increment moved by" column).
Every trial is also put in a class by the route its solve took (``ROUTES``): Newton alone
(or the reused factorization), the relaxation then Newton, the continuation, or the
dissipative relaxation (where the continuations failed).

``--path`` profiles bench_fe2.py's whole path instead (1 × 1 Q4, four cells, 100 steps to
10 %; about 8 min), where past the peak the routes, not the classes, decide the time.
``--cell-option KEY=VALUE`` (repeatable) sets the cells' solver (:class:`yade_fe2.gem.SolverOptions`).
Writes ``validation/results/fe2_trial_profile[_quick|_path][_KEY.VALUE[-...]].md`` / ``.json``.
"""
import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import _common as C  # noqa: E402
import bench_fe2  # noqa: E402

from yade_fe2.errors import ConvergenceError  # noqa: E402
from yade_fe2.fe2.biaxial import GemFactory  # noqa: E402
from yade_fe2.gem_law import GemLaw  # noqa: E402

KINDS = ("first", "large correction", "small correction")
#: The routes of a solve (gem.Cell.solve's cascade), from its counts.
ROUTES = ("Newton", "relaxation + Newton", "continuation", "dissipative relaxation")
#: Every cell trial of the run, in order (a dict each; see TimedLaw.trial).
TRIALS = []


class TimedLaw(GemLaw):
    """A GEM point law that records every trial: its wall time, its class and its counts."""

    split = 0.02

    def trial(self, dstrain):
        de = np.asarray(dstrain, float).reshape(3)
        if not np.any(de):  # the initial state's stress and tangent, not a step's solve
            return super().trial(de)
        prev = self.__dict__.get("_prev")
        moved = None if prev is None else float(np.linalg.norm(de - prev) / np.linalg.norm(de))
        if moved is None or moved > 0.5:  # as the core decides (gem.SolverOptions.predictor)
            kind = KINDS[0]
        else:
            kind = KINDS[1] if moved > self.split else KINDS[2]
        t0 = time.perf_counter()
        try:
            out = super().trial(de)
        except ConvergenceError:
            TRIALS.append({"point": self.point, "substep": self.substep, "kind": "failed", "moved": moved,
                           "ms": 1e3 * (time.perf_counter() - t0)})
            raise
        r = self.last
        self._prev = de
        TRIALS.append({"point": self.point, "substep": self.substep, "kind": kind, "moved": moved,
                       "ms": 1e3 * (time.perf_counter() - t0), "iterations": r.iterations,
                       "reused": r.reused_iterations, "damped": r.damped_iterations,
                       "relaxation": r.relaxation_steps, "dissipative": r.dissipative_steps,
                       "substeps": r.substeps, "route": route(r)})
        return out

    def commit(self):
        super().commit()
        self._prev = None
        self.substep += 1


def route(r):
    """The route a solve took, from its :class:`~yade_fe2.gem.StepResult`."""
    if r.dissipative_steps:
        return ROUTES[3]
    if r.damped_iterations:
        return ROUTES[2]
    return ROUTES[1] if r.relaxation_steps else ROUTES[0]


class TimedFactory(GemFactory):
    """:class:`GemFactory` whose laws are :class:`TimedLaw`."""

    def __call__(self, point):
        law = super().__call__(point)
        law.__class__ = TimedLaw
        law.point, law.substep, law._prev = int(point), 1, None
        return law


def summary(trials):
    """Counts and means of a list of trial records."""
    n = len(trials)
    if n == 0:
        return {"trials": 0}
    mean = lambda key: float(np.mean([t[key] for t in trials]))  # noqa: E731
    moved = [t["moved"] for t in trials if t["moved"] is not None]
    return {"trials": n, "moved_min": min(moved, default=None), "moved_max": max(moved, default=None),
            "ms_total": float(sum(t["ms"] for t in trials)), "ms_mean": mean("ms"),
            "ms_median": float(np.median([t["ms"] for t in trials])), "iterations": mean("iterations"),
            "damped": mean("damped"), "relaxation": mean("relaxation"), "reused": mean("reused"),
            "dissipative": mean("dissipative")}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="1x2 mesh, 3 steps (bench_fe2.py --quick's problem)")
    ap.add_argument("--path", action="store_true", help="bench_fe2.py's whole path: 1x1 mesh, 100 steps")
    ap.add_argument("--mesh", help="reduced mesh (default 2x4, quick 1x2, path 1x1)")
    ap.add_argument("--steps", type=int, help="load steps of 1e-3 (default 5, quick 3, path 100)")
    ap.add_argument("--cell-option", action="append", default=[], metavar="KEY=VALUE",
                    help="a setting of the cells' solver (yade_fe2.gem.SolverOptions; repeatable)")
    ap.add_argument("--grains", type=int, default=400, help="grains per cell (default 400, the peer's)")
    ap.add_argument("--results", help="folder of the results (default validation/results)")
    ap.add_argument("--split", type=float, default=0.02,
                    help="relative change of a repeated trial's increment above which it is a large correction")
    args = ap.parse_args(argv)
    if args.quick and args.path:
        ap.error("--quick and --path are two different problems; give one")
    from yade_fe2.gem import SolverOptions

    cell_options = SolverOptions.parse(args.cell_option)
    mesh = args.mesh or ("1x2" if args.quick else "1x1" if args.path else "2x4")
    steps = args.steps or (3 if args.quick else 100 if args.path else 5)
    if steps < 1 or args.grains < 2 or not 0 < args.split < 1:
        ap.error("--steps must be >= 1, --grains >= 2 and --split in (0, 1)")
    TimedLaw.split = args.split
    tag = C.options_tag(cell_options)
    out = os.path.join(C.WORK, "fe2_trial_profile", f"{mesh}_{steps}_{args.grains}{tag}")
    build, started, load = C.solver_key(), time.strftime("%Y-%m-%d %H:%M"), os.getloadavg()[0]
    C.log(f"FE² trial profile: {mesh} Q4, {args.grains}-grain cells, {steps} steps, one process")
    TRIALS.clear()
    run = bench_fe2.run(out, "gem", mesh, steps, args.grains, 1,
                        factory=TimedFactory(bench_fe2.PROBLEM["sigma3"], grains=args.grains, seed=1,
                                             options={"options": cell_options} if cell_options else {}))
    total, step_times, iterations = run["total_time"], run["step_times"], run["iterations_per_step"]

    # sub-steps: commits of a point, one per load step unless a step was cut back; the first
    # starts from the isotropic state, the later ones before the peak are alike
    substeps = sorted({t["substep"] for t in TRIALS})
    later = [t for t in TRIALS if t["substep"] > 1]
    by_kind = {k: summary([t for t in TRIALS if t["kind"] == k]) for k in KINDS}
    by_route = {k: summary([t for t in TRIALS if t.get("route") == k]) for k in ROUTES}
    later_kind = {k: summary([t for t in later if t["kind"] == k]) for k in KINDS}
    cell_ms = sum(t["ms"] for t in TRIALS)
    later_ms = sum(t["ms"] for t in later)
    per_step = []
    for s in substeps:
        ts = [t for t in TRIALS if t["substep"] == s]
        per_step.append({"substep": s, "trials": len(ts), "ms": float(sum(t["ms"] for t in ts)),
                         **{k: float(sum(t["ms"] for t in ts if t["kind"] == k)) for k in KINDS}})
    moved = sorted(t["moved"] for t in TRIALS if t["moved"] is not None)
    points = len({t["point"] for t in TRIALS})
    res = {"mesh": mesh, "points": points, "grains": args.grains, "steps": steps, "split": args.split, "build": build,
           "started": started, "load_average": load, "run_time": total, "step_times": step_times,
           "macro_iterations": iterations, "cell_time": cell_ms / 1e3, "by_kind": by_kind,
           "after_step_1": later_kind, "by_route": by_route, "cell_options": cell_options, "per_step": per_step,
           "moved_quantiles": {q: float(np.quantile(moved, q)) for q in (0.1, 0.25, 0.5, 0.75, 0.9)} if moved else {},
           "failed": sum(t["kind"] == "failed" for t in TRIALS), "stopped": run.get("stopped")}

    def kind_rows(table, ms_all):
        rows = []
        for k in KINDS:
            s = table[k]
            if not s["trials"]:
                rows.append([k, "0", "", "", "", "", "", "", "", ""])
                continue
            moved = ("" if s["moved_min"] is None else
                     f"{100 * s['moved_min']:.2g}–{100 * s['moved_max']:.2g} %")
            rows.append([k, str(s["trials"]), moved, f"{s['ms_mean']:.1f}", f"{s['ms_median']:.1f}",
                         f"{s['iterations']:.2f}", f"{s['damped']:.2f}", f"{s['relaxation']:.0f}",
                         f"{s['reused']:.2f}", f"{100 * s['ms_total'] / ms_all:.0f} %"])
        return rows

    header = ["trial", "trials", "increment moved by", "mean [ms]", "median [ms]", "Newton + PTC iterations", "of which PTC",
              "relaxation steps", "reused-factorization iterations", "share of the cell time"]
    what = " (quick)" if args.quick else " (whole path)" if args.path else ""
    opts = "" if not cell_options else f" Cells' solver settings (`--cell-option`): {C.options_text(cell_options)}."
    lines = [f"# FE² cell trials{what}: where a step's cell time goes", "",
             f"Started {started}; one process (load average {load:.1f} at the start, 2 cores); GEM build "
             f"{build}. bench_fe2.py's {'whole path' if args.path else 'reduced problem'}: {mesh} Q4 = {points} cells "
             f"of {args.grains} grains (seed 1), "
             f"smooth platens, σ3 = 0.1 MPa, {steps} steps of Δε = 1e-3, cells to 1e-8, macro residual 1e-6. "
             f"A repeated trial is a large correction where its increment moved by more than "
             f"{100 * args.split:g} % of its norm from the trial before.{opts}", "",
             C.md_table(["quantity", "value"], [
                 ["run (set-up included)", f"{total:.1f} s"],
                 ["cell trials, wall time in them", f"{len(TRIALS)}, {cell_ms / 1e3:.1f} s "
                  f"({100 * cell_ms / 1e3 / max(sum(step_times), 1e-300):.0f} % of the steps' {sum(step_times):.1f} s)"],
                 ["macro Newton iterations per step", " ".join(map(str, iterations))],
                 ["step wall times [s]", " ".join(f"{x:.2f}" for x in step_times)],
                 ["relative move of repeated trials' increments: 10 / 25 / 50 / 75 / 90 %",
                  " / ".join(f"{100 * v:.3g} %" for v in res["moved_quantiles"].values())],
                 ["failed trials (the macro step was cut)", str(res["failed"])],
                 *([["the run stopped", res["stopped"]]] if res["stopped"] else []),
             ]), "",
             f"## Sub-steps 2–{substeps[-1]} (the first starts from the isotropic state; a sub-step is a load "
             "step unless one was cut back)", "",
             C.md_table(header, kind_rows(later_kind, max(later_ms, 1e-300))) if later else "(one step only)", "",
             "## All steps", "", C.md_table(header, kind_rows(by_kind, max(cell_ms, 1e-300))), "",
             "## By the route of the solve (all steps)", "",
             "The cascade of `gem.Cell.solve`: Newton (or the reused factorization) alone; the relaxation then "
             "Newton; the pseudo-transient continuation; the dissipative relaxation, where the continuation "
             "failed (from Newton's start and, unless `restart_first=False`, from the committed state too).", "",
             C.md_table(["route", "trials", "mean [ms]", "median [ms]", "Newton + PTC iterations", "of which PTC",
                         "relaxation steps", "of which dissipative", "share of the cell time"],
                        [[k, str(v["trials"]), *(("", "", "", "", "", "", "0 %") if not v["trials"] else (
                            f"{v['ms_mean']:.1f}", f"{v['ms_median']:.1f}", f"{v['iterations']:.1f}",
                            f"{v['damped']:.1f}", f"{v['relaxation']:.0f}", f"{v['dissipative']:.0f}",
                            f"{100 * v['ms_total'] / max(cell_ms, 1e-300):.0f} %"))]
                         for k, v in by_route.items()]), "",
             "## Per sub-step: cell time by class [s]", "",
             C.md_table(["sub-step", "trials", "cells", *KINDS],
                        [[str(p["substep"]), str(p["trials"]), f"{p['ms'] / 1e3:.2f}",
                          *(f"{p[k] / 1e3:.2f}" for k in KINDS)] for p in per_step]), ""]
    name = "fe2_trial_profile" + ("_quick" if args.quick else "_path" if args.path else "")
    C.write_results(name + tag, lines, res, args.results)
    return res


if __name__ == "__main__":
    main()

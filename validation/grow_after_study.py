"""Does the macro solver's ``grow_after`` save time past the peak? The whole path of
``bench_fe2.py`` for cells of several seeds, without it and with it.

    /usr/bin/python3 validation/grow_after_study.py [--seeds 1,2,3] [--grow 2] [--quick]

``bench_fe2.py``'s whole path: 1 × 1 Q4, four identical 400-grain cells, smooth platens,
σ3 = 0.1 MPa, 100 steps of 1e-3 to 10 %, cells to 1e-8, macro residual 1e-6, 2 worker processes.
Per seed, one run without ``grow_after`` (the default) and one with it; the runs are resumable
(validation/work/grow_after_study/). The two runs of a seed take the same steps until the first
one that is cut back, and differ after it, once a cut-back sub-step grows again. The machine's
speed drifts between runs, so each run's time after that step is measured against its own time
before it (the same steps in both runs); the change of that ratio is the setting's effect.
Writes ``validation/results/grow_after_study[_quick].md`` / ``.json``.
"""
import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import _common as C  # noqa: E402
import bench_fe2  # noqa: E402


def run(seed, grow, steps, workers):
    """One whole-path run (resumed where it stopped); its curve, summary counts and failure."""
    from yade_fe2.fe2 import law_factory
    from yade_fe2.fe2.checkpoint import load_checkpoint

    out = os.path.join(C.WORK, "grow_after_study", f"s{seed}_{steps}_" + ("off" if grow is None else f"g{grow}"))
    C.log(f"seed {seed}, grow_after {grow}: {out}")
    kw = {} if grow is None else {"grow_after": grow}
    factory = law_factory("gem", bench_fe2.PROBLEM["sigma3"], grains=bench_fe2.PEER_GRAINS, seed=seed)
    curve, failure = C.fe2_biaxial_run(out, factory, law="gem", axial_strain=1e-3 * steps, steps=steps, mesh="1x1",
                                       mode="processes", workers=workers,
                                       **bench_fe2.PROBLEM, **kw)
    solver = load_checkpoint(os.path.join(out, "checkpoint.pkl"))["solver"]
    return {"out": out, "curve": curve, "failure": failure,
            "iterations": int(np.sum(curve["iterations"][1:])),
            "cutbacks": int(sum(r["cutbacks"] for r in solver["records"])),
            "regrown": int(solver.get("regrown_substeps", 0)), "builds": C.fe2_builds(out)}


def compare(off, on):
    """Where the two runs of a seed part, and each one's time after that step over before it."""
    q0, q1 = np.asarray(off["curve"]["q"]), np.asarray(on["curve"]["q"])
    w0, w1 = np.asarray(off["curve"]["wall_time"]), np.asarray(on["curve"]["wall_time"])
    n = min(len(q0), len(q1))
    apart = np.nonzero(np.abs(q0[:n] - q1[:n]) > 1e-9 * np.abs(q0[:n]).max())[0]
    if len(apart) == 0:
        return {"part_step": None}
    k = int(apart[0]) - 1  # the last step that is the same in both
    before0, before1 = w0[k] - w0[0], w1[k] - w1[0]
    after0, after1 = w0[-1] - w0[k], w1[-1] - w1[k]
    r0, r1 = after0 / before0, after1 / before1
    return {"part_step": k + 1, "before": [float(before0), float(before1)], "after": [float(after0), float(after1)],
            "ratio": [float(r0), float(r1)], "change": float(r1 / r0 - 1)}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", default="1,2,3", help="cell seeds (default 1,2,3)")
    ap.add_argument("--grow", type=int, default=2, help="grow_after of the second run of each seed (default 2)")
    ap.add_argument("--steps", type=int, help="load steps of 1e-3 (default 100, quick 30)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--quick", action="store_true", help="the path to 3 %% only")
    ap.add_argument("--results", help="folder of the results (default validation/results)")
    args = ap.parse_args(argv)
    seeds = C.parse_ints(args.seeds)
    steps = args.steps or (30 if args.quick else 100)
    if args.grow < 1 or steps < 1 or args.workers < 1 or not seeds:
        ap.error("--grow, --steps and --workers must be >= 1, and --seeds not empty")
    t0 = time.perf_counter()
    started = time.strftime("%Y-%m-%d %H:%M")
    rows, res = [], {"seeds": seeds, "grow_after": args.grow, "steps": steps, "workers": args.workers,
                     "started": started, "runs": []}
    for seed in seeds:
        off, on = run(seed, None, steps, args.workers), run(seed, args.grow, steps, args.workers)
        cmp = compare(off, on)
        q_end = [float(r["curve"]["q"][-1]) for r in (off, on)]
        res["runs"].append({"seed": seed, **cmp, "q_end": q_end,
                            **{f"{key}_{name}": r[key] for name, r in (("off", off), ("on", on))
                               for key in ("iterations", "cutbacks", "regrown", "failure", "builds")},
                            "steps_done": [len(r["curve"]["q"]) - 1 for r in (off, on)]})
        if cmp["part_step"] is None:
            timing = "the same steps"
        else:
            timing = f"{cmp['ratio'][0]:.2f} → {cmp['ratio'][1]:.2f} ({100 * cmp['change']:+.0f} %)"
        stopped = "; ".join(f"{name} stopped at step {len(r['curve']['q']) - 1}" for name, r in (("off", off), ("on", on))
                            if r["failure"])
        rows.append([str(seed), "never" if cmp["part_step"] is None else str(cmp["part_step"]),
                     f"{off['iterations']} / {on['iterations']}", f"{off['cutbacks']} / {on['cutbacks']}",
                     f"{off['regrown']} / {on['regrown']}", timing,
                     f"{q_end[0] / 1e6:.4f} / {q_end[1] / 1e6:.4f}" + (f" ({stopped})" if stopped else "")])
    changes = [r["change"] for r in res["runs"] if r.get("part_step")]
    res["changes"] = changes
    lines = [f"# grow_after on the whole path{' (quick)' if args.quick else ''}: {len(seeds)} cell seeds", "",
             f"Started {started}; {os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f} at the end. "
             f"bench_fe2.py's whole path: 1 × 1 Q4, four identical 400-grain "
             f"cells, smooth platens, σ3 = 0.1 MPa, {steps} steps of 1e-3, cells to 1e-8, macro residual 1e-6, "
             f"{args.workers} worker processes; each seed without grow_after and with grow_after = {args.grow}. "
             "Time: each run's time after the step where the two runs part over its own time before it "
             "(the same steps), since the machine's speed drifts between runs.", "",
             C.md_table(["seed", "runs part at step", "Newton iterations off / on", "cut-backs off / on",
                         "regrown sub-steps off / on", "time after / before, off → on", "q at the end off / on [MPa]"],
                        rows), "",
             (f"Where the paths part, the time ratio changed by {', '.join(f'{100 * c:+.0f} %' for c in changes)}."
              if changes else "The paths never part: grow_after changed nothing here."),
             "", "Builds: " + "; ".join(f"seed {r['seed']}: {r['builds_off']} / {r['builds_on']}" for r in res["runs"]),
             "", f"This invocation: {time.perf_counter() - t0:.0f} s (finished runs are reused).", ""]
    C.write_results("grow_after_study_quick" if args.quick else "grow_after_study", lines, res, args.results)
    return res


if __name__ == "__main__":
    main()

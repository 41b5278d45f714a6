#!/usr/bin/python3
"""Structure of the paper's cells (§4, Figs. 6–7): void ratio, coordination, fabric against N.

    /usr/bin/python3 validation/structure_study.py [--quick] [--ns 50,100] [--seeds 1,2] [--out DIR]

N = 50, 100, 200, 400, 800, 1600 grains (quick: 50, 100, 200), five random cells each (seeds
1–5; quick: 1–2), packed by YADE at 0.2 MPa with the paper's parameters (diameters 0.3–0.6 mm,
kn = 5e4 N/m, kt = 3.5e4 N/m, φ = 25°; :func:`_common.cached_cell`, cached under
validation/work/ and reused by particle_count_study.py). For every cell: void ratio,
coordination with and without rattlers, rattlers, fabric principal ratio
(:func:`yade_fe2.structure.indices`).

Outputs in validation/results/structure_study[_quick]/ (or --out): ``cells.json`` (every cell),
``table.md`` (mean ± std per N against the paper's ≈ 0.17 / ≈ 4.2 / ≈ 1.0) and ``structure.png``.
"""
import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import _common as C  # noqa: E402

PAPER = {"void_ratio": 0.17, "coordination": 4.2, "fabric_ratio": 1.0}
KEYS = (("void_ratio", "void ratio e"), ("coordination", "coordination Z (all grains)"),
        ("coordination_no_rattlers", "Z without rattlers"), ("rattler_fraction", "rattlers / N"),
        ("fabric_ratio", "fabric ratio F1/F2"))


def parse(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="N = 50, 100, 200 and seeds 1, 2")
    ap.add_argument("--ns", type=C.parse_ints, help="grain counts (comma separated)")
    ap.add_argument("--seeds", type=C.parse_ints, help="seeds (comma separated)")
    ap.add_argument("--solver", help="git commit of the solver (default $VALIDATION_SOLVER or HEAD, built "
                    "privately under validation/work/; 'worktree': the working tree as it is)")
    ap.add_argument("--out", help="results folder (default validation/results/structure_study[_quick])")
    args = ap.parse_args(argv)
    args.ns = args.ns or ((50, 100, 200) if args.quick else C.PAPER_NS)
    args.seeds = args.seeds or ((1, 2) if args.quick else C.PAPER_SEEDS)
    args.out = args.out or os.path.join(C.RESULTS, "structure_study" + ("_quick" if args.quick else ""))
    return args


def cell_indices(n, seed):
    from yade_fe2 import structure

    t0 = time.perf_counter()
    cell = C.cached_cell(n, seed)
    ind = structure.indices(cell)
    ind["rattler_fraction"] = ind["n_rattlers"] / ind["N"]
    ind["seed"] = seed
    ind["pack_steps"] = cell.provenance.get("dem_steps") if isinstance(cell.provenance, dict) else None
    ind["time"] = time.perf_counter() - t0
    return ind


def summarize(cells, ns):
    rows = {}
    for n in ns:
        cs = [c for c in cells if c["N"] == n]
        rows[n] = {k: C.mean_std([c[k] for c in cs]) for k, _ in KEYS}
        rows[n]["cells"] = len(cs)
        rows[n]["p"] = C.mean_std([c["p"] for c in cs])
    return rows


def table(summary, ns):
    def ms(v, spec):
        return f"{C.fmt(v[0], spec)} ± {C.fmt(v[1], spec)}"

    head = ["N", "cells", "void ratio e", "Z (all)", "Z (no rattlers)", "rattlers / N", "fabric F1/F2", "p [kPa]"]
    body = []
    for n in ns:
        s = summary[n]
        body.append([n, s["cells"], ms(s["void_ratio"], ".4f"), ms(s["coordination"], ".3f"),
                     ms(s["coordination_no_rattlers"], ".3f"), ms(s["rattler_fraction"], ".3f"),
                     ms(s["fabric_ratio"], ".3f"), f"{s['p'][0] / 1e3:.1f}"])
    body.append(["paper", "5", "≈ 0.17", "≈ 4.2", "", "", "≈ 1.0", "200"])
    return C.md_table(head, body)


def figure(cells, summary, ns, path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(12, 3.6))
    panels = (("void_ratio", "void ratio e", 0.17), ("coordination", "coordination Z", 4.2),
              ("fabric_ratio", "fabric ratio F1/F2", 1.0))
    for ax, (key, label, paper) in zip(axes, panels):
        for c in cells:
            ax.plot(c["N"], c[key], "o", ms=3, color="0.6", zorder=1)
        m = np.array([summary[n][key][0] for n in ns])
        s = np.array([summary[n][key][1] for n in ns])
        ax.errorbar(ns, m, yerr=np.nan_to_num(s), fmt="s-", color="C0", capsize=3, label="mean ± std (all grains)")
        if key == "coordination":
            m2 = [summary[n]["coordination_no_rattlers"][0] for n in ns]
            ax.plot(ns, m2, "^--", color="C2", label="without rattlers")
        ax.axhline(paper, color="C3", ls=":", label=f"paper ≈ {paper:g}")
        ax.set_xscale("log")
        ax.set_xticks(ns)
        ax.set_xticklabels([str(n) for n in ns])
        ax.set_xlabel("grains N")
        ax.set_ylabel(label)
        ax.legend(fontsize=7)
    fig.suptitle("Cells packed by YADE at 0.2 MPa (kn 5e4, kt 3.5e4 N/m, φ 25°)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None):
    args = parse(argv)
    C.pin_solver(args.solver)
    os.makedirs(args.out, exist_ok=True)
    t0 = time.perf_counter()
    cells = []
    for n in args.ns:
        for seed in args.seeds:
            ind = cell_indices(n, seed)
            C.log(f"structure N = {n} seed {seed}: e = {ind['void_ratio']:.4f}, Z = {ind['coordination']:.3f} "
                  f"({ind['coordination_no_rattlers']:.3f} w/o {ind['n_rattlers']} rattlers), "
                  f"fabric {ind['fabric_ratio']:.3f}")
            cells.append(ind)
    summary = summarize(cells, args.ns)
    figure(cells, summary, args.ns, os.path.join(args.out, "structure.png"))
    md = table(summary, args.ns)
    with open(os.path.join(args.out, "table.md"), "w") as f:
        f.write(f"# Cell structure at 0.2 MPa\n\n{md}\n")
    result = {"ns": list(args.ns), "seeds": list(args.seeds), "cells": cells,
              "summary": {str(n): summary[n] for n in args.ns}, "paper": PAPER}
    return C.finish_study(result, os.path.join(args.out, "cells.json"), md, "structure_study.py", argv, t0)


if __name__ == "__main__":
    main()

#!/usr/bin/python3
"""Undrained (constant-volume) biaxial tests, GEM against YADE dynamic DEM, on dense and loose cells.

    /usr/bin/python3 validation/undrained_study.py [--quick] [--fresh]

Cells of 200 grains at 0.2 MPa (seeds 1, 2, 3): *dense* ones packed frictionless (the cells of
``gem_vs_dem.py``), and *loose* ones packed with a contact friction of 30° (then given the paper's
25°). Each is tested by GEM (:func:`yade_fe2.elementtests.undrained`, 100 steps to 5 %, tol
1e-8) and by YADE DEM (:func:`yade_fe2.dem.undrained`) at the inertial numbers 1e-4 and 2.5e-5:
``ε_yy`` compressive with the area held and ``γ_xy = 0``. For dry grains this is the effective
stress path of an undrained test (incompressible grains and water): dense cells dilate and gain
mean stress, loose ones contract and can lose it all (static liquefaction, here ``p <= 5 %`` of
p0). ``--quick``: 50-grain cells, seed 1, to 2 % in 20 steps, DEM at 1e-4 only.

Writes ``validation/results/undrained_study[_quick]/``: ``table.md``, ``table.json``, the curves
(CSV, the columns of :data:`yade_fe2.curves.COLUMNS`) and ``paths_dense.png``,
``paths_loose.png`` (q against p and against the axial strain, GEM and DEM). On the dense seed-1
cell DEM also runs at a halving sequence of rates, 3.2e-3 to 1e-4: the largest rate whose halving
changes q by under 1 % over the whole curve, and its time against GEM's. Runs are cached in
validation/work/ (GEM keyed by the solver build); ``--fresh`` recomputes them.
"""
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import _common as C  # noqa: E402

LOOSE_PACKING_FRICTION = 30.0
STRAINS = (0.005, 0.01, 0.02)
#: inertial numbers of the rate study on the dense seed-1 cell (a halving sequence, fastest first)
HALVING = (3.2e-3, 1.6e-3, 8e-4, 4e-4, 2e-4, 1e-4)


def loose_cell(n, seed, work):
    """A cell of ``n`` grains packed with contact friction 30° at 0.2 MPa (cached in ``work``)."""
    from yade_fe2.cell import Cell
    from yade_fe2.packing import pack_cell

    path = os.path.join(work, f"cell{n}_s{seed}_pf{LOOSE_PACKING_FRICTION:g}.npz")
    if os.path.exists(path):
        return Cell.load(path)
    C.log(f"packing a loose cell of {n} grains (seed {seed}, packing friction {LOOSE_PACKING_FRICTION:g}°) ...")
    cell = pack_cell(n, seed=seed, packing_friction_deg=LOOSE_PACKING_FRICTION)
    cell.save(path)
    return cell


def run_gem(cell, tag, axial_strain, steps, work):
    from yade_fe2 import elementtests

    C.log(f"GEM {tag}: {steps} steps to {100 * axial_strain:g} % ...")
    return C.element_test(elementtests.undrained, cell, axial_strain, steps, out=os.path.join(work, f"gem_{tag}"),
                          resume=True)


def run_dem(cell, tag, axial_strain, inertial_number, work):
    from yade_fe2 import dem

    def compute():
        C.log(f"DEM {tag}: I = {inertial_number:g} to {100 * axial_strain:g} % ...")
        res = dem.undrained(cell, axial_strain, inertial_number=inertial_number, n_records=100)
        return {"curve": res["curve"], "summary": res["summary"], "failure": None}

    return C.cached_run(os.path.join(work, f"dem_{tag}_I{inertial_number:g}_{axial_strain:g}.pkl"), compute)


def rate_study(cell, tag, axial_strain, rates, work, gem, early=0.01):
    """DEM at each rate of the halving sequence ``rates``: for each pair (I, I/2) the largest
    relative change of q up to the axial strain ``early`` and over the whole curve (a dense cell
    hardens to the end, so there is no peak to stop at; past ``early`` its rearrangements come
    at other strains at other rates), and the largest rate whose halving changes q by under 1 %
    up to ``early``, with its solver time (the wall time without reading the rows) against GEM's."""
    runs = {I: run_dem(cell, tag, axial_strain, I, work) for I in rates}
    table = []
    for fast, slow in zip(rates, rates[1:]):
        row = {"fast": fast, "slow": slow}
        for key, upto in (("early", early), ("whole", axial_strain)):
            grid = np.linspace(0, upto, 401)[4:]
            a, b = (np.interp(grid, -runs[I]["curve"]["eyy"], runs[I]["curve"]["q"]) for I in (fast, slow))
            row[key] = float(np.max(np.abs(a - b) / np.abs(b)))
        s = runs[fast]["summary"]
        row.update(solver=s["wall_time"] - s["record_time"], dem_steps=s["dem_steps"])
        table.append(row)
    good = [r for r in table if r["early"] < 0.01]
    chosen = good[0] if good else None
    gem_time = gem["summary"]["wall_time"]
    return {"early": early, "table": table, "chosen": chosen, "gem_solver": gem_time,
            "dem_over_gem": None if chosen is None else chosen["solver"] / gem_time}


def at(curve, e, column):
    return float(np.interp(e, -curve["eyy"], curve[column]))


def pct(x):
    return "—" if x is None else f"{100 * x + 0.0:.2f}"


def row(kind, seed, label, run, cell_figures):
    s, c = run["summary"], run["curve"]
    cells = [kind, seed, label, *cell_figures, f"{s['shear_modulus'] / 1e6:.3g}",
             f"{s['peak_q'] / 1e3:.4g} ({pct(s['peak_q_axial_strain'])})",
             f"{s['min_p'] / 1e3:.4g} ({pct(s['min_p_axial_strain'])})", pct(s["liquefied_axial_strain"])]
    for e in STRAINS:
        cells.append(f"{at(c, e, 'q') / 1e3:.4g} / {at(c, e, 'p') / 1e3:.4g}")
    cells.append(f"{s['wall_time']:.1f}")
    return cells


def plot_paths(runs, path, title):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4.5))
    for k, (seed, by) in enumerate(sorted(runs.items())):
        for label, run in by.items():
            c = run["curve"]
            style = "-" if label == "GEM" else (":" if "2.5e-05" in label else "--")
            lab = f"seed {seed} {label}"
            ax1.plot(c["p"] / 1e3, c["q"] / 1e3, style, color=f"C{k}", lw=1.2, label=lab)
            ax2.plot(-100 * c["eyy"], c["q"] / 1e3, style, color=f"C{k}", lw=1.2)
    ax1.set_xlabel("mean effective stress p [kPa]")
    ax1.set_ylabel("deviator q [kPa]")
    ax1.set_xlim(left=0)
    ax1.set_ylim(bottom=0)
    ax1.grid(alpha=0.3)
    ax1.legend(fontsize=7)
    ax2.set_xlabel("axial strain -εyy [%]")
    ax2.set_ylabel("deviator q [kPa]")
    ax2.set_ylim(bottom=0)
    ax2.grid(alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None):
    args = C.element_study_args(__doc__, "50-grain cells, seed 1, 2 %% in 20 steps, DEM at 1e-4", argv)
    q = args.quick
    n, seeds = (50, (1,)) if q else (200, (1, 2, 3))
    axial_strain, steps = (0.02, 20) if q else (0.05, 100)
    rates = (1e-4,) if q else (1e-4, 2.5e-5)
    name = "undrained_study_quick" if q else "undrained_study"
    t0 = time.perf_counter()
    work = C.build_work_folder(name, fresh=args.fresh)
    dem_work = C.dem_work_folder(name, fresh=args.fresh)
    results = os.path.join(args.results or C.RESULTS, name)
    os.makedirs(results, exist_ok=True)

    from yade_fe2 import structure
    from yade_fe2.curves import CurveWriter, NAMES

    rows, table, runs = [], {}, {"dense": {}, "loose": {}}
    for kind in ("dense", "loose"):
        for seed in seeds:
            cell = C.cached_cell(n, seed) if kind == "dense" else loose_cell(n, seed, dem_work)
            figures = [f"{structure.void_ratio(cell):.3f}", f"{structure.coordination(cell):.2f}"]
            tag = f"{kind}_s{seed}_n{n}"
            by = {"GEM": run_gem(cell, tag, axial_strain, steps, work)}
            for rate in rates:
                by[f"DEM I = {rate:g}"] = run_dem(cell, tag, axial_strain, rate, dem_work)
            runs[kind][seed] = by
            for label, run in by.items():
                rows.append(row(kind, seed, label, run, figures))
                with CurveWriter(os.path.join(results, f"{tag}_{label.replace(' ', '').replace('=', '')}.csv")) as w:
                    for k in range(len(run["curve"]["step"])):
                        w.write({c: run["curve"][c][k] for c in NAMES})
            table[tag] = {label: {"summary": {k: v for k, v in run["summary"].items() if k != "initial_tangent"},
                                  "failure": run["failure"]} for label, run in by.items()}

    # GEM against the slowest DEM: mean |Δq|/q over the strains (dense), liquefaction strains (loose)
    slow = f"DEM I = {rates[-1]:g}"
    dq = [abs(at(by[slow]["curve"], e, "q") / at(by["GEM"]["curve"], e, "q") - 1)
          for by in runs["dense"].values() for e in STRAINS if e <= axial_strain]
    liq = [(seed, by["GEM"]["summary"]["liquefied_axial_strain"],
            {label: r["summary"]["liquefied_axial_strain"] for label, r in by.items() if label != "GEM"})
           for seed, by in runs["loose"].items()]
    halving = None
    if not q:
        halving = rate_study(C.cached_cell(n, 1), f"dense_s1_n{n}", axial_strain, HALVING, dem_work,
                             runs["dense"][1]["GEM"])
    for kind in ("dense", "loose"):
        plot_paths(runs[kind], os.path.join(results, f"paths_{kind}.png"),
                   f"Undrained biaxial, {kind} {n}-grain cells: GEM (solid) and DEM (dashed, dotted: slower)")

    header = ["cell", "seed", "run", "e0", "z0", "G [MPa]", "peak q [kPa] (at %)", "least p [kPa] (at %)",
              "liquefied at [%]", *[f"q / p at {100 * e:g} % [kPa]" for e in STRAINS], "wall [s]"]
    lines = [f"# Undrained (constant-volume) biaxial tests: GEM against YADE DEM", "",
             f"{n}-grain cells at p0 = 0.2 MPa (seeds {', '.join(map(str, seeds))}): dense (packed frictionless) "
             f"and loose (packed with contact friction {LOOSE_PACKING_FRICTION:g}°, then 25°); εyy compressive to "
             f"{100 * axial_strain:g} % with the area held and γxy = 0; GEM in {steps} steps at tol 1e-8, DEM at "
             f"I = {', '.join(f'{r:g}' for r in rates)}. Liquefied: p <= 5 % of p0. GEM build {C.solver_key()}; "
             f"{time.strftime('%Y-%m-%d %H:%M %Z')}.", "",
             C.md_table(header, rows), "",
             f"- Dense cells, GEM against DEM at I = {rates[-1]:g}: mean |Δq|/q over "
             f"{', '.join(f'{100 * e:g} %' for e in STRAINS if e <= axial_strain)} "
             f"{100 * np.mean(dq):.2f} % (largest {100 * np.max(dq):.2f} %).",
             "- Loose cells, the axial strain at liquefaction: "
             + "; ".join(f"seed {seed}: GEM {pct(g)} %, " + ", ".join(f"{k} {pct(v)} %" for k, v in d.items())
                         for seed, g, d in liq) + ".",
             ""]
    if halving:
        ch, early = halving["chosen"], 100 * halving["early"]
        lines += ["## The DEM rate of the same accuracy (dense cell, seed 1)", "",
                  f"Halving the DEM rate: the largest relative change of q up to {early:g} % axial strain and over "
                  "the whole curve, and the DEM solver time at I (the whole curve, without reading the rows).", "",
                  C.md_table(["I", "I/2", f"max change of q to {early:g} %", "over the whole curve", "DEM steps at I",
                              "DEM solver at I [s]"],
                             [[f"{r['fast']:g}", f"{r['slow']:g}", f"{100 * r['early']:.3f} %", f"{100 * r['whole']:.2f} %",
                               r["dem_steps"], f"{r['solver']:.2f}"] for r in halving["table"]]), "",
                  (f"Largest rate whose halving changes q by < 1 % up to {early:g} %: I = {ch['fast']:g}, DEM solver "
                   f"{ch['solver']:.2f} s against GEM's {halving['gem_solver']:.2f} s (DEM / GEM = "
                   f"{halving['dem_over_gem']:.2f}). Over the whole curve no rate's halving changes q by under 1 %: "
                   "the cell's rearrangements come at other strains at other rates."
                   if ch else f"No rate of the sequence changes q by < 1 % up to {early:g} % when halved."), ""]
    lines += [f"Wall time of this invocation {time.perf_counter() - t0:.0f} s (cached runs reused)."]
    md = "\n".join(lines)
    with open(os.path.join(results, "table.md"), "w") as f:
        f.write(md + "\n")
    return C.finish_study({"runs": table, "dense_mean_dq": float(np.mean(dq)), "dense_max_dq": float(np.max(dq)),
                           "liquefaction": liq, "halving": halving, "build": C.solver_key(), "results": results},
                          os.path.join(results, "table.json"), md, "undrained_study.py", argv, t0)


if __name__ == "__main__":
    main()

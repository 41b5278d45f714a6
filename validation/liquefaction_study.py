#!/usr/bin/python3
"""Stress-controlled cyclic undrained tests by GEM: cycles to liquefaction against the cyclic
stress ratio (the liquefaction resistance curve) of loose and dense 200-grain cells.

    /usr/bin/python3 validation/liquefaction_study.py [--quick] [--fresh]

:func:`yade_fe2.elementtests.cyclic_stress` in axial shear: the shear stress
``τ = (σxx - σyy)/2`` on a triangular wave of ``CSR × p0`` (compression first) at constant volume
from p0 = 0.2 MPa, 40 steps per cycle, every step in static equilibrium (cells to 1e-8) with τ
on its target to 1e-6 p0, up to :data:`CYCLES` cycles. Liquefaction is the first of
``p <= 5 %`` of p0, a double amplitude axial strain of 5 %, or flow (no strain increment up
to 5 % brings τ to its target). Cells:

- *loose* (packed with contact friction 30°, then 25°: those of ``undrained_study.py``), seeds
  1–3, at each CSR of :data:`LOOSE_CSR`; seed 1 also at 80 steps per cycle (the step size);
- *dense* (packed frictionless: those of ``gem_vs_dem.py``), seeds 1–3, at :data:`DENSE_CSR`.

The seed-1 runs are checked against YADE's dynamic DEM on the same packing, driven through the
axial strains GEM's rows found (:func:`yade_fe2.dem.constant_volume_path`), at the inertial
numbers :data:`DEM_I` (the dense cells at the first only): its τ against GEM's targets, its p
against GEM's. YADE DEM's own stress-controlled test (:func:`yade_fe2.dem.cyclic_stress`) runs
on the cells and rates of :data:`DEM_STRESS` at every CSR: its cycles to liquefaction against
GEM's.

Where τ jumps across its target between two equilibria of the cell, the step ends in the one
past it if that misses the target by at most 5e-3 p0 (a *snap*, counted in the table); a test
that stops on an instability the stress control cannot cross is listed with its failure and
counts as "no liquefaction up to" the cycle it reached.

``--quick``: 50-grain cells of seed 1, two CSRs each, 6 cycles of 16 steps. Writes
``validation/results/liquefaction_study[_quick]/``: ``table.md``, ``table.json``,
``resistance.png`` (CSR against N_L) and each run's per-cycle CSV. GEM runs are cached in
validation/work/ (keyed by the solver build); ``--fresh`` recomputes them.
"""
import hashlib
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import _common as C  # noqa: E402
from undrained_study import loose_cell  # noqa: E402

LOOSE_CSR = (0.06, 0.07, 0.08, 0.09, 0.10, 0.12)
DENSE_CSR = (0.2, 0.3, 0.4)
CYCLES = 30
P0 = 2e5
#: YADE DEM's inertial numbers along GEM's strain paths (seed 1; the loose cell's at both)
DEM_I = (1e-4, 2.5e-5)
#: YADE DEM's own stress-controlled tests: the seeds of each kind of cell, and their inertial
#: numbers (the loose seed-2 cell also at the slower one)
DEM_STRESS = {"loose": {1: (1e-4,), 2: (1e-4, 2.5e-5)}, "dense": {1: (1e-4,)}}


def run(cell, tag, csr, cycles, per, work):
    from yade_fe2 import elementtests

    C.log(f"GEM {tag}: CSR {csr:g}, up to {cycles} cycles of {per} steps ...")
    return C.element_test(elementtests.cyclic_stress, cell, csr, cycles, per, pressure=P0, resume=True,
                          out=os.path.join(work, f"gem_{tag}_csr{csr:g}_c{cycles}_{per}"))


def replay(cell, tag, csr, res, per, work, inertial_number):
    """YADE DEM along the axial strains the GEM run found (its rows), cached beside it; None where
    GEM made no step."""
    from yade_fe2 import dem

    path = res["curve"]["eyy"]
    if len(path) < 2:
        return None
    C.log(f"DEM {tag}: GEM's path at CSR {csr:g}, {len(path) - 1} rows, I = {inertial_number:g} ...")
    key = hashlib.sha256(np.ascontiguousarray(path, float).tobytes()).hexdigest()[:10]  # the path itself
    return C.cached_run(os.path.join(work, f"dem_{tag}_csr{csr:g}_{per}_I{inertial_number:g}_{key}.pkl"),
                        lambda: dem.constant_volume_path(cell, path, P0, inertial_number=inertial_number))


def dem_figures(g, d, csr, per):
    """DEM along GEM's path against GEM: the largest |Δτ| over τa (in the first cycle, and in all)
    and |Δp| over p0, and DEM's largest r_u."""
    from yade_fe2 import curves

    tg, td = (curves.cyclic_shear(c)[0] for c in (g["curve"], d["curve"]))
    return {"dtau_first": float(np.max(np.abs(td - tg)[:per + 1]) / (csr * P0)),
            "dtau": float(np.max(np.abs(td - tg)) / (csr * P0)),
            "dp": float(np.max(np.abs(d["curve"]["p"] - g["curve"]["p"])) / P0),
            "ru_max": float(1.0 - np.min(d["curve"]["p"]) / d["curve"]["p"][0]),
            "wall_time": d["summary"]["wall_time"]}


def dem_stress(cell, tag, csr, cycles, per, inertial_number, work):
    """YADE DEM's own stress-controlled test (cached; it does not depend on GEM's build)."""
    from yade_fe2 import dem

    C.log(f"DEM {tag}: stress-controlled, CSR {csr:g}, up to {cycles} cycles, I = {inertial_number:g} ...")
    return C.cached_run(os.path.join(work, f"dem_stress_{tag}_csr{csr:g}_c{cycles}_{per}_I{inertial_number:g}.pkl"),
                        lambda: dem.cyclic_stress(cell, csr, cycles, per, P0, inertial_number=inertial_number))


def figures(res, per):
    """One table row's figures of a run."""
    s, c = res["summary"], res["curve"]
    cyc = s.get("cycles") or []
    return {"n_l": s.get("liquefaction_cycle"), "criterion": s.get("liquefaction_criterion"),
            "cycles_reached": (len(c["p"]) - 1) / per, "ru_max": float(1.0 - np.min(c["p"]) / c["p"][0]),
            "gamma_first": cyc[0]["gamma_amplitude"] if cyc else None,
            "gamma_last": cyc[-1]["gamma_amplitude"] if cyc else None,
            "max_stress_error": s.get("max_stress_error"), "max_ev": float(np.max(np.abs(c["ev"]))),
            "snaps": len(s.get("snaps", [])), "max_snap_error": s.get("max_snap_error", 0.0),
            "trials_per_step": s.get("trials_per_step"), "wall_time": s.get("wall_time"),
            "failure": res["failure"]}


def plot_resistance(table, path, title):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.5, 4.5))
    marks = {"loose": "o", "dense": "s"}
    reach = 1.0
    for i, key in enumerate(sorted({(r["kind"], r["seed"], r["steps_per_cycle"]) for r in table})):
        kind, seed, per = key
        rows = sorted((r for r in table if (r["kind"], r["seed"], r["steps_per_cycle"]) == key), key=lambda r: r["csr"])
        done = [(r["n_l"], r["csr"]) for r in rows if r["n_l"] is not None]
        # none up to the cycles reached: open marks, a little apart per series, with an arrow
        none = [(r["cycles_reached"] * 1.08 ** i, r["csr"]) for r in rows if r["n_l"] is None]
        label = f"{kind} seed {seed}" + ("" if per == 40 else f", {per} steps/cycle")
        line, = ax.plot(*zip(*done), marks[kind] + "-", label=label, ms=8 - i) if done else \
            ax.plot([], [], marks[kind], label=label)
        reach = max([reach] + [x for x, _ in none])
        if none:
            ax.plot(*zip(*none), marks[kind], mfc="none", ms=8 - i, color=line.get_color())
            for x, y in none:
                ax.annotate("", (x * 1.5, y), (x, y), arrowprops=dict(arrowstyle="->", color=line.get_color()))
        for j, rate in enumerate(sorted({k for r in rows for k in r.get("dem_stress", {})}, key=float, reverse=True)):
            pts = [(d["n_l"] if d["n_l"] is not None else d["cycles_reached"] * 1.25, r["csr"])
                   for r in rows for d in [r.get("dem_stress", {}).get(rate)] if d]
            ax.plot(*zip(*pts), "x" if j == 0 else "+", ms=8, color=line.get_color(), ls=":",
                    label=f"DEM {kind} seed {seed}, I = {rate} (at the right: none)")
    ax.set_xscale("log")
    ax.set_xlim(right=2.0 * reach)
    ax.set_xlabel("cycles to liquefaction N_L (open, arrow: none up to there)")
    ax.set_ylabel("cyclic stress ratio τa / p0")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None):
    args = C.element_study_args(__doc__, "50-grain cells of seed 1, two CSRs each, 6 short cycles", argv)
    q = args.quick
    n, seeds = (50, (1,)) if q else (200, (1, 2, 3))
    loose_csr, dense_csr = ((0.1, 0.15), (0.2, 0.3)) if q else (LOOSE_CSR, DENSE_CSR)
    cycles, per, finer = (6, 16, ()) if q else (CYCLES, 40, (80,))
    name = "liquefaction_study_quick" if q else "liquefaction_study"
    t0 = time.perf_counter()
    work = C.build_work_folder(name, fresh=args.fresh)
    dem_work = C.dem_work_folder(name, fresh=args.fresh)
    loose_work = os.path.join(C.WORK, ("undrained_study_quick" if q else "undrained_study") + "_dem")
    os.makedirs(loose_work, exist_ok=True)
    results = os.path.join(args.results or C.RESULTS, name)
    os.makedirs(results, exist_ok=True)

    from yade_fe2.elementtests import write_cycles

    table = []
    for kind, csrs in (("loose", loose_csr), ("dense", dense_csr)):
        for seed in seeds:
            cell = loose_cell(n, seed, loose_work) if kind == "loose" else C.cached_cell(n, seed)
            tag = f"{kind}_s{seed}_n{n}"
            for steps in (per,) + (finer if kind == "loose" and seed == 1 else ()):
                for csr in csrs:
                    res = run(cell, tag, csr, cycles, steps, work)
                    row = dict(figures(res, steps), kind=kind, seed=seed, csr=csr, steps_per_cycle=steps)
                    if seed == 1 and steps == per:
                        for rate in DEM_I[:None if kind == "loose" and not q else 1]:
                            d = replay(cell, tag, csr, res, steps, work, rate)
                            if d is not None:
                                row.setdefault("dem", {})[f"{rate:g}"] = dem_figures(res, d, csr, steps)
                    if steps == per:
                        for rate in DEM_STRESS[kind].get(seed, ())[:None if not q else 1]:
                            d = dem_stress(cell, tag, csr, cycles, steps, rate, dem_work)
                            row.setdefault("dem_stress", {})[f"{rate:g}"] = dict(
                                figures({"summary": d["summary"], "curve": d["curve"], "failure": None}, steps),
                                wall_time=d["summary"]["wall_time"])
                    table.append(row)
                    if res["summary"].get("cycles"):
                        write_cycles(res["summary"]["cycles"], os.path.join(results, f"{tag}_csr{csr:g}_{steps}_cycles.csv"))

    plot_resistance(table, os.path.join(results, "resistance.png"),
                    f"{n}-grain cells, p0 = 0.2 MPa, stress-controlled cyclic undrained (axial shear): GEM (solid), "
                    "YADE DEM (x, +, dotted)")

    def nl(r):
        if r["n_l"] is not None:
            return f"{r['n_l']:.3g} ({r['criterion']})"
        return f"none in {r['cycles_reached']:.3g}" + (" (stopped)" if r["failure"] else "")

    rows = [[r["kind"], r["seed"], f"{r['csr']:g}", r["steps_per_cycle"], nl(r), f"{r['ru_max']:.3f}",
             C.fmt(None if r["gamma_first"] is None else 100 * r["gamma_first"], ".3g"),
             C.fmt(None if r["gamma_last"] is None else 100 * r["gamma_last"], ".3g"),
             f"{r['max_stress_error']:.1e}" if r["max_stress_error"] is not None else "-", f"{r['max_ev']:.0e}",
             f"{r['snaps']}" + (f" ({r['max_snap_error']:.1e})" if r["snaps"] else ""),
             f"{r['trials_per_step']:.2f}" if r["trials_per_step"] else "-", f"{r['wall_time']:.1f}",
             (r["failure"] or "")[:160]] for r in table]
    dem_rows = [[r["kind"], f"{r['csr']:g}", rate, nl(r), f"{100 * d['dtau_first']:.2f}", f"{100 * d['dtau']:.2f}",
                 f"{100 * d['dp']:.2f}", f"{r['ru_max']:.3f}", f"{d['ru_max']:.3f}", f"{d['wall_time']:.1f}"]
                for r in table for rate, d in r.get("dem", {}).items()]
    def nl_dem(d):
        return f"{d['n_l']:.3g} ({d['criterion']})" if d["n_l"] is not None else f"none in {d['cycles_reached']:.3g}"

    dem_stress_rows = [[r["kind"], r["seed"], f"{r['csr']:g}", rate, nl(r), nl_dem(d),
                        C.fmt(None if r["gamma_first"] is None else 100 * r["gamma_first"], ".3g"),
                        C.fmt(None if d["gamma_first"] is None else 100 * d["gamma_first"], ".3g"),
                        f"{r['ru_max']:.3f}", f"{d['ru_max']:.3f}", f"{d['max_stress_error']:.1e}",
                        f"{d['wall_time']:.1f}"]
                       for r in table for rate, d in r.get("dem_stress", {}).items()]
    stopped = [r for r in table if r["failure"]]
    errors = [r["max_stress_error"] for r in table if r["max_stress_error"] is not None]
    clean = [r["max_stress_error"] for r in table if r["max_stress_error"] is not None and not r["snaps"]]
    snaps = [r for r in table if r["snaps"]]
    md = [f"# Liquefaction resistance by GEM (stress-controlled cyclic undrained tests)\n",
          f"Run {time.strftime('%Y-%m-%d %H:%M')}; GEM build {C.solver_key()}; {n}-grain cells at p0 = 0.2 MPa, axial "
          f"shear, {per} steps per cycle, up to {cycles} cycles; τ on its target to 1e-6 p0, cells to 1e-8. "
          "N_L: the cycle of liquefaction (p <= 5 % of p0, 5 % double amplitude axial strain, or flow). "
          "γa: the shear strain amplitude εxx - εyy of the first and last complete cycles.\n",
          C.md_table(["cells", "seed", "CSR", "steps/cycle", "N_L", "r_u max", "γa first [%]", "γa last [%]",
                      "max |τ - τ*|/p0", "max |εv|", "snaps (max error/p0)", "trials/step", "wall [s]", "stopped by"],
                     rows),
          "",
          f"- Largest stress error of the tests without a snap: {max(clean, default=0.0):.2e} p0; over all rows "
          f"{max(errors):.2e} p0. {sum(r['snaps'] for r in snaps)} snaps in {len(snaps)} of {len(table)} tests (τ jumps "
          "across its target between two equilibria: the step ends in the one past it, within 5e-3 p0); "
          f"{len(stopped)} tests stopped on an instability the stress control could not cross.",
          "", "## YADE DEM along GEM's strain path (seed 1)\n",
          "DEM on the same packing driven through the axial strains of GEM's rows at constant volume "
          "(`dem.constant_volume_path`), at the inertial number I: how far its τ is from GEM's targets (in the "
          "first cycle, and over the whole path), and its p from GEM's.\n",
          C.md_table(["cells", "CSR", "I", "GEM N_L", "max |τ_DEM - τ*| / τa, cycle 1 [%]", "all cycles [%]",
                      "max |p_DEM - p_GEM| / p0 [%]", "GEM r_u max", "DEM r_u max", "DEM wall [s]"], dem_rows),
          "", "## YADE DEM's own stress-controlled test (`dem.cyclic_stress`)\n",
          "The same packings and waves by YADE's dynamic DEM: the driven strain at a constant rate, reversed where "
          "τ reaches its targets (checked every 10 DEM steps, so rows overshoot them slightly); the same "
          "liquefaction criteria.\n",
          C.md_table(["cells", "seed", "CSR", "I", "GEM N_L", "DEM N_L", "GEM γa first [%]", "DEM γa first [%]",
                      "GEM r_u max", "DEM r_u max", "DEM max |τ - τ*|/p0", "DEM wall [s]"], dem_stress_rows),
          "", f"Wall time of the study: {time.perf_counter() - t0:.0f} s (cached runs not recomputed)."]
    with open(os.path.join(results, "table.md"), "w") as f:
        f.write("\n".join(md) + "\n")
    result = {"runs": table, "results": results, "max_stress_error": max(errors),
              "max_stress_error_without_snaps": max(clean, default=0.0), "stopped": len(stopped)}
    return C.finish_study(result, os.path.join(results, "table.json"), "\n".join(md), "liquefaction_study.py", argv, t0)


if __name__ == "__main__":
    main()

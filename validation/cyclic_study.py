#!/usr/bin/python3
"""Cyclic undrained (constant-volume) tests, GEM against YADE dynamic DEM: modulus degradation,
damping and cyclic liquefaction from grain contacts.

    /usr/bin/python3 validation/cyclic_study.py [--quick] [--fresh]

Strain-controlled cycles of ``ε_yy`` (0 → -a → +a → 0, compression first) with the cell's area
held and ``γ_xy = 0``, from the isotropic p0 = 0.2 MPa (:func:`yade_fe2.elementtests.cyclic`, 40
GEM steps per cycle at tol 1e-8; :func:`yade_fe2.dem.cyclic`, 40 rows per cycle, at the inertial
numbers 1e-4 and 2.5e-5):

- *dense* 200-grain cells (seeds 1–3, packed frictionless: the cells of ``gem_vs_dem.py``), 3
  cycles at each amplitude of :data:`AMPLITUDES`: the secant shear modulus over the exact
  tangent's (G/G_max) and the damping ratio against the shear strain amplitude
  ``γ_a = ε_xx - ε_yy`` (about twice the axial one), the degradation curves of soil dynamics,
  and the pore pressure ratio ``r_u = 1 - p/p0`` they build;
- the same dense cells in *simple shear* (γxy cycled at twice those amplitudes, the same γa);
- *loose* 200-grain cells (packed with contact friction 30°, then 25°: those of
  ``undrained_study.py``), up to 20 cycles at each amplitude of :data:`LOOSE_AMPLITUDES`,
  stopped at liquefaction (``p <= 5 %`` of p0): ``r_u`` cycle by cycle and the cycles to
  liquefaction.

DEM runs on seed 1 only; the seed-1 cells are also run by GEM with finer steps, the step-size
counterpart of DEM's rate: the loose one with 80, 160 and 320 steps per cycle
(:data:`LOOSE_STEPS`), the dense one with 80 and 160 at :data:`DENSE_STEP_AMPLITUDES`. ``--quick``: 50-grain cells, seed 1, two amplitudes, fewer cycles and
16 steps per cycle, DEM at 1e-4 only. Writes ``validation/results/cyclic_study[_quick]/``:
``table.md``, ``table.json``, ``degradation.png``, ``pore_pressure.png``, the loops of seed 1
(``loops_dense.png``, ``loops_simple.png``, ``loops_loose.png``) and each run's per-cycle CSV. Runs are cached in
validation/work/ (GEM keyed by the solver build); ``--fresh`` recomputes them.
"""
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import _common as C  # noqa: E402
from undrained_study import loose_cell  # noqa: E402

#: axial strain amplitudes of the dense cells' degradation curves
AMPLITUDES = (1e-5, 3e-5, 1e-4, 3e-4, 1e-3, 3e-3)
#: axial strain amplitudes of the loose cells
LOOSE_AMPLITUDES = (1e-3, 2e-3, 4e-3)
#: GEM steps per cycle of the loose seed-1 cell's step-size study (the first is every run's)
LOOSE_STEPS = (40, 80, 160, 320)
#: the dense seed-1 cell's step-size study: these amplitudes also at 80 and 160 steps per cycle
DENSE_STEP_AMPLITUDES = (1e-3, 3e-3)
P0 = 2e5


def run_gem(cell, tag, amplitude, cycles, per, work, shear="axial"):
    from yade_fe2 import elementtests

    C.log(f"GEM {tag}: {cycles} cycles of ±{100 * amplitude:g} % in {per} steps each ...")
    return C.element_test(elementtests.cyclic, cell, amplitude, cycles, per, pressure=P0, resume=True, shear=shear,
                          out=os.path.join(work, f"gem_{tag}_a{amplitude:g}_c{cycles}_{per}"))


def run_dem(cell, tag, amplitude, cycles, per, inertial_number, work, shear="axial"):
    from yade_fe2 import dem

    def compute():
        C.log(f"DEM {tag}: {cycles} cycles of ±{100 * amplitude:g} % at I = {inertial_number:g} ...")
        res = dem.cyclic(cell, amplitude, cycles, per, pressure=P0, inertial_number=inertial_number, shear=shear)
        return {"curve": res["curve"], "summary": res["summary"], "failure": None}

    return C.cached_run(os.path.join(work, f"dem_{tag}_a{amplitude:g}_c{cycles}_{per}_I{inertial_number:g}.pkl"),
                        compute)


def figures(run, g0):
    """The table's figures of one run: G/G_max, damping and r_u of the first and last complete
    cycles (None where it liquefied within its first cycle), and where it liquefied."""
    s = run["summary"]
    out = {"cycles_done": s["cycles_done"], "liquefied_cycle": s["liquefied_cycle"], "max_ru": s["max_ru"],
           "wall_time": s["wall_time"]}
    first, last = (s["cycles"][0], s["cycles"][-1]) if s["cycles"] else (None, None)

    def of(cycle, name, scale=1.0):
        return None if cycle is None else cycle[name] / scale

    out.update(gamma_amplitude=of(first, "gamma_amplitude"),
               g_ratio_first=of(first, "shear_modulus", g0), g_ratio_last=of(last, "shear_modulus", g0),
               damping_first=of(first, "damping_ratio"), damping_last=of(last, "damping_ratio"),
               ru_first=of(first, "ru_end"), ru_last=of(last, "ru_end"))
    return out


def plot_degradation(dense, path, title):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4.3))
    for (kind, seed, label), rows in sorted(dense.items()):
        ga = [100 * r["gamma_amplitude"] for r in rows]
        style = "o-" if label == "GEM" else ("s--" if "0.0001" in label else "^:")
        color = f"C{seed - 1}" if label == "GEM" else "k"
        kw = dict(ms=4, lw=1)
        if kind == "simple":  # open markers, purple (GEM) or grey (DEM)
            color, kw["mfc"] = ("C4" if label == "GEM" else "0.4"), "none"
        a1.semilogx(ga, [r["g_ratio_first"] for r in rows], style, color=color,
                    label=f"{'simple shear, ' if kind == 'simple' else ''}seed {seed} {label}", **kw)
        a2.semilogx(ga, [100 * r["damping_first"] for r in rows], style, color=color, **kw)
    a1.set_xlabel("shear strain amplitude γa [%]")
    a1.set_ylabel("G / G_max (first cycle)")
    a1.set_ylim(0, 1.05)
    a2.set_xlabel("shear strain amplitude γa [%]")
    a2.set_ylabel("damping ratio D [%] (first cycle)")
    a2.set_ylim(bottom=0)
    for a in (a1, a2):
        a.grid(alpha=0.3, which="both")
    a1.legend(fontsize=7)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_pore_pressure(loose, path, title):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    amps = sorted({a for (_, _, a) in loose})
    fig, axes = plt.subplots(1, len(amps), figsize=(4.5 * len(amps), 4), squeeze=False)
    for ax, a in zip(axes[0], amps):
        for (seed, label, amp), (run, per) in sorted(loose.items()):
            if amp != a:
                continue
            p = run["curve"]["p"]
            gem = label.startswith("GEM")
            style = "-" if label == "GEM" else (":" if gem else ("--" if "0.0001" in label else "-."))
            color = (f"C{seed - 1}" if label == "GEM" else "0.5") if gem else "k"
            ax.plot(np.arange(len(p)) / per, 1 - p / p[0], style, color=color, lw=1, label=f"seed {seed} {label}")
        ax.axhline(0.95, color="r", lw=0.8, ls="-.")
        ax.set_title(f"±{100 * a:g} % axial")
        ax.set_xlabel("cycles")
        ax.set_ylabel("r_u = 1 - p/p0")
        ax.set_ylim(-0.05, 1.0)
        ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=7)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_loops(runs, path, title, shear):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from yade_fe2.curves import cyclic_shear

    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4.3))
    for k, (label, run) in enumerate(runs.items()):
        c = run["curve"]
        tau, gamma = cyclic_shear(c, shear)
        a1.plot(100 * gamma, tau / 1e3, "-", color=f"C{k}", lw=0.9, label=label)
        a2.plot(c["p"] / 1e3, tau / 1e3, "-", color=f"C{k}", lw=0.9)
    a1.set_xlabel("shear strain " + ("γ = εxx - εyy" if shear == "axial" else "γxy") + " [%]")
    a1.set_ylabel(("τ = (σxx - σyy)/2" if shear == "axial" else "τ = σxy") + " [kPa]")
    a2.set_xlabel("mean effective stress p [kPa]")
    a2.set_ylabel("τ [kPa]")
    a2.set_xlim(left=0)
    for a in (a1, a2):
        a.grid(alpha=0.3)
    a1.legend(fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None):
    args = C.element_study_args(__doc__, "50-grain cells, seed 1, 2 amplitudes, DEM at 1e-4", argv)
    q = args.quick
    n, seeds = (50, (1,)) if q else (200, (1, 2, 3))
    amplitudes, loose_amplitudes = ((1e-4, 1e-3), (4e-3,)) if q else (AMPLITUDES, LOOSE_AMPLITUDES)
    cycles, loose_cycles, per = (2, 4, 16) if q else (3, 20, 40)
    rates = (1e-4,) if q else (1e-4, 2.5e-5)
    name = "cyclic_study_quick" if q else "cyclic_study"
    t0 = time.perf_counter()
    work = C.build_work_folder(name, fresh=args.fresh)
    dem_work = C.dem_work_folder(name, fresh=args.fresh)
    loose_work = os.path.join(C.WORK, ("undrained_study_quick" if q else "undrained_study") + "_dem")
    os.makedirs(loose_work, exist_ok=True)
    results = os.path.join(args.results or C.RESULTS, name)
    os.makedirs(results, exist_ok=True)

    from yade_fe2.elementtests import write_cycles

    dense, loose, table, loops = {}, {}, [], {"dense": {}, "simple": {}, "loose": {}}
    g0 = {}
    studies = (("dense", amplitudes, cycles, "axial"), ("simple", [2 * a for a in amplitudes], cycles, "simple"),
               ("loose", loose_amplitudes, loose_cycles, "axial"))
    for kind, amps, ncyc, shear in studies:
        for seed in seeds:
            cell = loose_cell(n, seed, loose_work) if kind == "loose" else C.cached_cell(n, seed)
            tag = f"{kind}_s{seed}_n{n}"
            for a in amps:
                by = {"GEM": (run_gem(cell, tag, a, ncyc, per, work, shear), per)}
                g0[(kind, seed)] = by["GEM"][0]["summary"]["shear_modulus_tangent"]
                if seed == 1:
                    for rate in rates:
                        by[f"DEM I = {rate:g}"] = (run_dem(cell, tag, a, ncyc, per, rate, dem_work, shear), per)
                    finer = () if q else (LOOSE_STEPS[1:] if kind == "loose" else
                                          (80, 160) if kind == "dense" and a in DENSE_STEP_AMPLITUDES else ())
                    for steps in finer:
                        by[f"GEM {steps} steps/cycle"] = (run_gem(cell, tag, a, ncyc, steps, work), steps)
                for label, (run, steps) in by.items():
                    f = figures(run, g0[(kind, seed)])
                    table.append(dict(f, kind=kind, seed=seed, amplitude=a, run=label, steps_per_cycle=steps,
                                      failure=run["failure"]))
                    write_cycles(run["summary"]["cycles"], os.path.join(
                        results, f"{tag}_a{a:g}_{label.replace(' ', '').replace('=', '').replace('/', '')}_cycles.csv"))
                    if kind != "loose" and steps == per:
                        dense.setdefault((kind, seed, label), []).append(f)
                    else:
                        loose[(seed, label, a)] = (run, steps)
                    if seed == 1 and a == {"dense": 1e-3, "simple": 2e-3}.get(kind, amps[-1]) and steps == per:
                        loops[kind][f"{label}, ±{100 * a:g} %"] = run

    plot_degradation(dense, os.path.join(results, "degradation.png"),
                     f"Dense {n}-grain cells, p0 = 0.2 MPa: GEM (colours), DEM seed 1 (black); open: simple shear")
    plot_pore_pressure(loose, os.path.join(results, "pore_pressure.png"),
                       f"Loose {n}-grain cells: pore pressure ratio, GEM (colours; grey: finer steps) and DEM "
                       "seed 1 (black)")
    for kind, title in (("dense", "dense cell"), ("simple", "dense cell, simple shear"), ("loose", "loose cell")):
        if loops[kind]:
            plot_loops(loops[kind], os.path.join(results, f"loops_{kind}.png"), f"{title}, seed 1",
                       "simple" if kind == "simple" else "axial")

    # findings: GEM against the slowest DEM on the dense seed-1 cell, the threshold strain, liquefaction
    slow = f"DEM I = {rates[-1]:g}"
    pairs = [(r, next(d for d in table if d["kind"] == "dense" and d["seed"] == 1 and d["run"] == slow
                      and d["amplitude"] == r["amplitude"]))
             for r in table if r["kind"] == "dense" and r["seed"] == 1 and r["run"] == "GEM"]
    dg = [abs(d["g_ratio_first"] / g["g_ratio_first"] - 1) for g, d in pairs]
    dd = [(g["amplitude"], g["damping_first"], d["damping_first"]) for g, d in pairs]
    simple = [(r, next(d for d in table if d["kind"] == "simple" and d["seed"] == 1 and d["run"] == slow
                       and d["amplitude"] == r["amplitude"]))
              for r in table if r["kind"] == "simple" and r["seed"] == 1 and r["run"] == "GEM"]
    dg_simple = [abs(d["g_ratio_first"] / g["g_ratio_first"] - 1) for g, d in simple]
    g_max = {kind: g0[(kind, 1)] for kind in ("dense", "simple") if (kind, 1) in g0}
    steps_check = [(a, r["steps_per_cycle"], r["g_ratio_first"] / g["g_ratio_first"] - 1,
                    r["damping_first"] / g["damping_first"] - 1)
                   for g, _ in pairs for a in [g["amplitude"]]
                   for r in table if r["kind"] == "dense" and r["seed"] == 1 and r["amplitude"] == a
                   and r["run"].startswith("GEM ")]
    threshold = {seed: max((r["amplitude"] for r in table if r["kind"] == "dense" and r["run"] == "GEM"
                            and r["seed"] == seed and abs(r["ru_last"]) < 1e-4 and r["damping_first"] < 1e-3),
                           default=None) for seed in seeds}
    liq = {(r["seed"], r["run"], r["amplitude"]): r["liquefied_cycle"] for r in table if r["kind"] == "loose"}

    def spread(a, gem):
        """The loose seed-1 runs at amplitude ``a`` by GEM (or DEM): their liquefaction cycles, or
        r_u at the end where a run did not liquefy."""
        runs = [r for r in table if r["kind"] == "loose" and r["seed"] == 1 and r["amplitude"] == a
                and r["run"].startswith("GEM") == gem]
        return ", ".join(f"{r['liquefied_cycle']:.2f}" if r["liquefied_cycle"] is not None
                         else f"none (r_u {r['ru_last']:.2f})" for r in runs)

    def pct(x, spec=".3g"):
        return "—" if x is None else f"{100 * x:{spec}}"

    def pair(a, b, spec, scale=1.0):
        return "—" if a is None else f"{scale * a:{spec}} / {scale * b:{spec}}"

    header = ["cell", "seed", "a [%]", "run", "γa [%]", "G/Gmax 1st / last", "D [%] 1st / last",
              "r_u 1st / last", "cycles", "liquefied in cycle", "wall [s]"]
    rows = [[r["kind"], r["seed"], f"{100 * r['amplitude']:g}", r["run"], pct(r["gamma_amplitude"]),
             pair(r["g_ratio_first"], r["g_ratio_last"], ".3f"), pair(r["damping_first"], r["damping_last"], ".3g", 100),
             pair(r["ru_first"], r["ru_last"], ".3g"), r["cycles_done"],
             "—" if r["liquefied_cycle"] is None else f"{r['liquefied_cycle']:.2f}", f"{r['wall_time']:.1f}"]
            for r in table]
    lines = ["# Cyclic undrained (constant-volume) tests: GEM against YADE DEM", "",
             f"{n}-grain cells at p0 = 0.2 MPa (seeds {', '.join(map(str, seeds))}); εyy cycled 0 → -a → +a → 0 "
             f"with the area held and γxy = 0, {per} GEM steps (tol 1e-8) or DEM rows per cycle; dense cells "
             f"{cycles} cycles, loose cells up to {loose_cycles} (stopped at liquefaction, p <= 5 % of p0); DEM on "
             f"seed 1 at I = {', '.join(f'{r:g}' for r in rates)}. G/Gmax: the cycle's secant τa/γa over the exact "
             f"initial tangent's G of the same cell (GEM); D: the loop's area over 4π W. GEM build {C.solver_key()}; "
             f"{time.strftime('%Y-%m-%d %H:%M %Z')}.", "",
             C.md_table(header, rows), "",
             f"- Dense seed 1, GEM against DEM at I = {rates[-1]:g}: G/Gmax of the first cycle differs by "
             f"{100 * np.mean(dg):.2f} % on average (at most {100 * np.max(dg):.2f} %); the first cycle's damping "
             + ", ".join(f"±{100 * a:g} %: {100 * g:.3g} / {100 * d:.3g} %" for a, g, d in dd) + " (GEM / DEM).",
             f"- Simple shear (γxy cycled at ±{', '.join(f'{200 * a:g}' for a in amplitudes)} %, the same γa as the "
             f"axial tests): G_max (the exact tangent's) of seed 1 is {g_max['simple'] / 1e6:.2f} MPa against "
             f"{g_max['dense'] / 1e6:.2f} MPa in axial (pure) shear, the cell's anisotropy; G/G_max of the first cycle "
             + ", ".join(f"{g['g_ratio_first']:.3f}" for g, _ in simple) + " (axial: "
             + ", ".join(f"{g['g_ratio_first']:.3f}" for g, _ in pairs) + "), damping "
             + ", ".join(f"{100 * g['damping_first']:.3g}" for g, _ in simple) + " % (axial: "
             + ", ".join(f"{100 * g['damping_first']:.3g}" for g, _ in pairs) + " %); GEM against DEM at "
             f"I = {rates[-1]:g}: G/G_max within {100 * np.mean(dg_simple):.2f} % on average "
             f"(at most {100 * np.max(dg_simple):.2f} %), damping " + ", ".join(
                 f"{100 * g['damping_first']:.3g}/{100 * d['damping_first']:.3g}" for g, d in simple) + " %.",
             *([] if not steps_check else [
                 "- Dense seed 1, GEM's step size: the first cycle's G/G_max and damping at finer steps against "
                 f"{per} steps per cycle: " + "; ".join(f"±{100 * a:g} %, {k} steps: {100 * dg_:+.2f} %, {100 * dd_:+.2f} %"
                                                     for a, k, dg_, dd_ in steps_check) + "."]),
             "- Below a threshold amplitude (first-cycle damping under 0.1 % and |r_u| < 1e-4 after the cycles) "
             "hardly a contact slides and no pore pressure builds up, as below the threshold shear strain of sands; "
             "the largest such amplitude: " + ", ".join(f"seed {s}: {pct(t, 'g')} %" for s, t in threshold.items())
             + ". Where every contact sticks GEM's loop is the line of the exact tangent (damping ~1e-7 %), while "
             "DEM's damping there is a rate effect (it falls with the rate).",
             "- Loose cells, the cycle of liquefaction: " + "; ".join(
                 f"seed {s} {label} ±{100 * a:g} %: " + ("none" if c is None else f"{c:.2f}")
                 for (s, label, a), c in sorted(liq.items())) + ".",
             *([] if q else ["- On the loose seed-1 cell the cycle of liquefaction (r_u at the end of the last cycle "
                             "where none) moves with GEM's step size as DEM's with its rate: " + "; ".join(
                                 f"±{100 * a:g} %: GEM {spread(a, True)} over {LOOSE_STEPS[0]}–{LOOSE_STEPS[-1]} "
                                 f"steps per cycle, DEM {spread(a, False)} over I = "
                                 + ", ".join(f"{r:g}" for r in rates) for a in loose_amplitudes)
                             + ". The collapses of a loose structure are instabilities whose outcome depends on the "
                             "path to them: neither count is a converged figure on 200-grain cells."]),
             "", f"Wall time of this invocation {time.perf_counter() - t0:.0f} s (cached runs reused)."]
    md = "\n".join(lines)
    with open(os.path.join(results, "table.md"), "w") as f:
        f.write(md + "\n")
    return C.finish_study({"runs": table, "dense_mean_dg": float(np.mean(dg)), "dense_max_dg": float(np.max(dg)),
                           "damping_first": dd, "dense_steps": steps_check,
                           "simple_mean_dg": float(np.mean(dg_simple)), "simple_max_dg": float(np.max(dg_simple)),
                           "g_max": g_max, "threshold_amplitude": {str(k): v for k, v in threshold.items()},
                           "liquefied_cycle": [[s, label, a, c] for (s, label, a), c in sorted(liq.items())], "build": C.solver_key(), "results": results},
                          os.path.join(results, "table.json"), md, "cyclic_study.py", argv, t0)


if __name__ == "__main__":
    main()

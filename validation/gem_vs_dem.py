#!/usr/bin/python3
"""GEM against YADE dynamic DEM: drained biaxial tests of the same 200-grain cells.

    /usr/bin/python3 validation/gem_vs_dem.py [--quick] [--fresh]

For each seed (1, 2, 3; quick: 1, 2) the cell packed by YADE (cached in validation/work/) is
tested by GEM (:func:`yade_fe2.elementtests.biaxial`, 100 steps to 10 %, tol 1e-8; quick: 50
steps to 5 %) and by YADE DEM (:func:`yade_fe2.dem.biaxial`) at decreasing inertial numbers
(1.6e-3, 4e-4, 1e-4, 2.5e-5; quick: the first three). GEM is also run with half the step on
seed 1 (to 5 %) to show its own step-size error.

Outputs in validation/results/gem_vs_dem[_quick]/: the curves (CSV, columns of
:data:`yade_fe2.curves.COLUMNS`), an overlay PNG per seed (stress ratio and εv against axial
strain) and ``table.md`` / ``table.json``: initial E, ν, σ1/σ3 at 1, 2 and 5 % axial strain,
first-peak ratio, with differences to GEM, and the DEM–GEM difference up to the first peak as
the rate goes down. GEM runs resume from their checkpoints in validation/work/ (keyed by the
solver build, so a rebuilt core starts afresh) and DEM runs are cached there; ``--fresh``
recomputes everything.
"""
import argparse
import json
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import _common as C  # noqa: E402

STRAINS = (0.01, 0.02, 0.05)


def run_gem(cell, seed, axial_strain, steps, work, label):
    from yade_fe2 import elementtests
    from yade_fe2.errors import ConvergenceError

    out = os.path.join(work, f"gem_s{seed}_{steps}steps_{axial_strain:g}")

    def progress(row):
        if row["step"] and (row["step"] % 10 == 0 or row["step_time"] > 3):
            C.log(f"  GEM {label} step {row['step']}/{row['total_steps']}: -eyy {100 * -row['eyy']:.2f} %, "
                  f"R {row['stress_ratio']:.4f}, it {int(row['iterations'])}, damped {row['damped_iterations']}, "
                  f"{row['step_time']:.2f} s")

    C.log(f"GEM {label}: seed {seed}, {steps} steps to {100 * axial_strain:g} % ...")
    try:
        res = elementtests.biaxial(cell, axial_strain, steps, out=out, progress=progress, resume=True)
        failure = None
    except ConvergenceError as exc:
        res = exc.result
        failure = {"seed": seed, "label": label or "GEM", "step": exc.step, "where": exc.where,
                   "message": str(exc.__cause__ or exc), "full_message": str(exc)}
        C.log(f"  GEM FAILED: {exc}")
    s = res["summary"]
    C.log(f"  {s['steps_done']} steps, {s['wall_time']:.1f} s, E = {s['young'] / 1e6:.4g} MPa, ν = {s['poisson']:.4f}, "
          f"peak R = {s['peak_stress_ratio']:.4f}" + (" (resumed)" if s["resumed"] else ""))
    return {"curve": res["curve"], "summary": s, "failure": failure, "csv": res["files"]["csv"]}


def run_dem(cell, seed, I, axial_strain, work):
    from yade_fe2 import dem

    def compute():
        C.log(f"DEM seed {seed} I = {I:g} to {100 * axial_strain:g} % ...")
        r = dem.biaxial(cell, axial_strain=axial_strain, inertial_number=I, n_records=100)
        s = r["summary"]
        C.log(f"  {s['dem_steps']} steps in {s['wall_time']:.1f} s, E = {s['young'] / 1e6:.4g} MPa, "
              f"ν = {s['poisson']:.4f}, peak R = {s['peak_stress_ratio']:.4f} at {100 * s['peak_axial_strain']:.2f} %")
        return {"curve": r["curve"], "summary": s}

    return C.cached_run(os.path.join(work, f"dem_s{seed}_I{I:g}_{axial_strain:g}.pkl"), compute)


def write_curve(curve, path):
    from yade_fe2.curves import CurveWriter, NAMES

    with CurveWriter(path) as w:
        for k in range(len(curve["step"])):
            w.write({n: curve[n][k] for n in NAMES})


def figures(curve, summary):
    k = C.first_peak(curve)
    r = C.at_strain(curve, np.array(STRAINS))
    return {"E": summary["young"], "nu": summary["poisson"], "R": dict(zip(STRAINS, r)),
            "first_peak": float(curve["stress_ratio"][k]), "first_peak_strain": float(C.axial(curve)[k]),
            "peak": summary["peak_stress_ratio"]}


def plot_seed(seed, gem, gem_fine, dems, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a1, a2) = plt.subplots(2, 1, figsize=(7, 8), sharex=True)
    cmap = plt.get_cmap("viridis")
    Is = sorted(dems, reverse=True)
    for n, I in enumerate(Is):
        c = dems[I]["curve"]
        col = cmap(0.15 + 0.7 * n / max(len(Is) - 1, 1))
        a1.plot(100 * C.axial(c), c["stress_ratio"], "-", color=col, lw=1, label=f"DEM I = {I:g}")
        a2.plot(100 * C.axial(c), 100 * c["ev"], "-", color=col, lw=1)
    for g, style, lab in ((gem, "k-", "GEM"), (gem_fine, "r--", "GEM, half step")):
        if g is None:
            continue
        c = g["curve"]
        lab += " (stopped: no convergence)" if g["failure"] else ""
        a1.plot(100 * C.axial(c), c["stress_ratio"], style, lw=1.8, label=lab)
        a2.plot(100 * C.axial(c), 100 * c["ev"], style, lw=1.8)
    a1.set_ylabel("stress ratio σ1/σ3")
    a2.set_ylabel("volumetric strain εv = 1 - A/A0 [%]")
    a2.set_xlabel("axial strain -εyy [%]")
    for a in (a1, a2):
        a.grid(alpha=0.3)
    a1.legend(fontsize=8)
    a1.set_title(f"Drained biaxial, 200 grains (seed {seed}), σ3 = 0.2 MPa: GEM vs YADE DEM")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def pct(a, b):
    return f"{100 * (a - b) / b:+.2f} %" if np.isfinite(a) and np.isfinite(b) else "n/a"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="seeds 1-2, to 5 %% in 50 steps, 3 DEM rates")
    ap.add_argument("--fresh", action="store_true", help="ignore cached GEM checkpoints and DEM runs")
    args = ap.parse_args(argv)
    quick = args.quick
    seeds = (1, 2) if quick else (1, 2, 3)
    axial_strain, steps = (0.05, 50) if quick else (0.10, 100)
    rates = (1.6e-3, 4e-4, 1e-4) if quick else (1.6e-3, 4e-4, 1e-4, 2.5e-5)
    name = "gem_vs_dem_quick" if quick else "gem_vs_dem"
    work = C.build_work_folder(name, args.fresh)
    results = os.path.join(C.RESULTS, name)
    os.makedirs(results, exist_ok=True)
    t0 = time.perf_counter()

    data, failures = {}, []
    for seed in seeds:
        cell = C.cached_cell(200, seed)
        gem = run_gem(cell, seed, axial_strain, steps, work, "")
        fine = None
        if seed == seeds[0]:
            e2 = min(axial_strain, 0.05)
            fine = run_gem(cell, seed, e2, int(round(2 * steps * e2 / axial_strain)), work, "half step")
        dems = {I: run_dem(cell, seed, I, axial_strain, work) for I in rates}
        for g in (gem, fine):
            if g and g["failure"]:
                failures.append(g["failure"])
        data[seed] = {"gem": gem, "fine": fine, "dem": dems}
        write_curve(gem["curve"], os.path.join(results, f"seed{seed}_gem.csv"))
        if fine:
            write_curve(fine["curve"], os.path.join(results, f"seed{seed}_gem_half_step.csv"))
        for I, d in dems.items():
            write_curve(d["curve"], os.path.join(results, f"seed{seed}_dem_I{I:g}.csv"))
        plot_seed(seed, gem, fine, dems, os.path.join(results, f"seed{seed}_overlay.png"))

    # -- tables ----------------------------------------------------------------------------------
    head = ["seed", "run", "E [MPa]", "ν", "R(1 %)", "R(2 %)", "R(5 %)", "first peak R (at %)",
            "ΔE", "Δν", "ΔR(1 %)", "ΔR(2 %)", "ΔR(5 %)"]
    rows, conv_rows, table = [], [], {}
    for seed, d in data.items():
        g = figures(d["gem"]["curve"], d["gem"]["summary"])
        table[seed] = {"gem": g, "dem": {}, "gem_wall": d["gem"]["summary"]["wall_time"]}
        runs = [("GEM", g, d["gem"])]
        if d["fine"]:
            runs.append(("GEM half step", figures(d["fine"]["curve"], d["fine"]["summary"]), d["fine"]))
            table[seed]["gem_half_step"] = runs[-1][1]
        for I in sorted(d["dem"], reverse=True):
            f = figures(d["dem"][I]["curve"], d["dem"][I]["summary"])
            table[seed]["dem"][I] = f
            runs.append((f"DEM I = {I:g}", f, d["dem"][I]))
        for label, f, _ in runs:
            diffs = ["", "", "", "", ""] if label == "GEM" else [
                pct(f["E"], g["E"]), pct(f["nu"], g["nu"])] + [pct(f["R"][e], g["R"][e]) for e in STRAINS]
            rows.append([seed, label, f"{f['E'] / 1e6:.4g}", f"{f['nu']:.4f}"]
                        + [f"{f['R'][e]:.4f}" if np.isfinite(f["R"][e]) else "n/a" for e in STRAINS]
                        + [f"{f['first_peak']:.4f} ({100 * f['first_peak_strain']:.2f})"] + diffs)
        # DEM approaching GEM as the rate goes down: difference up to GEM's first peak
        kg = C.first_peak(d["gem"]["curve"])
        upto = float(C.axial(d["gem"]["curve"])[kg])
        for I in sorted(d["dem"], reverse=True):
            dc = d["dem"][I]["curve"]
            grid = np.linspace(0, upto, 201)[1:]
            rg, rd = C.at_strain(d["gem"]["curve"], grid), C.at_strain(dc, grid)
            ok = np.isfinite(rg) & np.isfinite(rd)
            dif = np.abs(rd[ok] - rg[ok]) / rg[ok]
            ev_g, ev_d = C.at_strain(d["gem"]["curve"], grid, "ev"), C.at_strain(dc, grid, "ev")
            s = d["dem"][I]["summary"]
            kd = C.first_peak(dc)
            conv = {"max": float(dif.max()), "mean": float(dif.mean()),
                    "ev_max_abs": float(np.nanmax(np.abs(ev_d - ev_g))), "wall": s["wall_time"],
                    "wall_to_peak": float(dc["wall_time"][kd]), "steps": s["dem_steps"], "upto": upto}
            table[seed]["dem"][I]["vs_gem_to_peak"] = conv
            conv_rows.append([seed, f"{I:g}", f"{100 * upto:.2f}", f"{100 * conv['mean']:.3f} %",
                              f"{100 * conv['max']:.3f} %", f"{100 * conv['ev_max_abs']:.4f}",
                              s["dem_steps"], f"{s['wall_time']:.1f}", f"{conv['wall_to_peak']:.1f}",
                              f"{d['gem']['summary']['wall_time']:.1f}", f"{d['gem']['curve']['wall_time'][kg]:.1f}"])
    # beyond the first peak: GEM against the spread of the DEM runs
    spread_rows = []
    for seed, d in data.items():
        g = table[seed]["gem"]
        for e in STRAINS:
            vals = [table[seed]["dem"][I]["R"][e] for I in d["dem"]]
            vals = [v for v in vals if np.isfinite(v)]
            if vals and np.isfinite(g["R"][e]):
                spread_rows.append([seed, f"{100 * e:g} %", f"{g['R'][e]:.4f}", f"{min(vals):.4f} – {max(vals):.4f}",
                                    "yes" if min(vals) <= g["R"][e] <= max(vals) else
                                    f"no ({pct(g['R'][e], np.mean(vals))} from the DEM mean)"])
    lines = [f"# GEM vs YADE DEM, drained biaxial of 200-grain cells{' (quick)' if quick else ''}", "",
             f"σ3 = the cell's -σxx (0.2 MPa); GEM {steps} steps to {100 * axial_strain:g} % at tol 1e-8; DEM at inertial "
             f"numbers {', '.join(f'{I:g}' for I in rates)}; E and ν fitted over the first 2.5e-4 of axial strain "
             "(plane strain, isotropic). Differences relative to GEM of the same seed. "
             f"Solver build {C.solver_key()}; {time.strftime('%Y-%m-%d %H:%M')}.", "",
             C.md_table(head, rows), "",
             "## DEM approaching GEM as the rate goes down (σ1/σ3, up to GEM's first peak)", "",
             C.md_table(["seed", "I", "GEM first peak at [%]", "mean |ΔR|/R", "max |ΔR|/R", "max |Δεv| [%]",
                         "DEM steps", "DEM wall [s]", "DEM wall to its first peak [s]", "GEM wall [s]",
                         "GEM wall to its first peak [s]"], conv_rows), "",
             "## GEM against the range of the DEM runs (all rates; beyond the first peak DEM runs scatter)", "",
             C.md_table(["seed", "axial strain", "GEM R", "DEM R (all rates)", "GEM inside?"], spread_rows), ""]
    if failures:
        lines += ["## GEM solver failures", ""] + [f"- seed {f['seed']}, {f['label']}: step {f['step']} ({f['where']}): "
                                                    f"{f['message']}" for f in failures] + [""]
    lines.append(f"Total time {time.perf_counter() - t0:.0f} s (cached runs not recomputed).")
    text = "\n".join(lines)
    print(text)
    with open(os.path.join(results, "table.md"), "w") as f:
        f.write(text + "\n")
    C.write_json({"table": {str(s): {**v, "dem": {str(I): x for I, x in v["dem"].items()}} for s, v in table.items()},
                  "failures": failures, "rates": rates, "axial_strain": axial_strain, "steps": steps},
                 os.path.join(results, "table.json"))
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""FE² strip footing against the bearing capacity of plasticity theory (a study beyond the paper).

A rigid rough strip footing of half-width B = 1 cm pushed into a weightless layer (6 × 4 cm, half
of the problem by symmetry; :mod:`yade_fe2.fe2.footing`) under a surcharge p0 = 0.2 MPa, one
50-grain GEM cell (seed 1, packed at p0: the mesh study's cell) at every Gauss point, to a
settlement s/B = 0.5 in 50 steps, on the Q4 meshes 6×4, 12×8 and 24×16 (the last about an hour
on two workers; ``--quick``: 3×2, s/B = 0.05 in 5 steps, 30-grain cells). Resumable; a run that
stops keeps its converged steps, is resumed once with the larger budgets :data:`RETRY` (the
table says so), and if it stops again is reported.

The reference is Prandtl's ``N_q = exp(π tan φ) tan²(45° + φ/2)``, the bearing capacity ``q_u/p0``
of a weightless rigid-plastic Mohr–Coulomb layer under a surcharge, for two friction angles of
the same cell: the peak of its own drained biaxial test at p0 (``sin φ = (R - 1)/(R + 1)``, R the
first peak of σ1/σ3; GEM, 50 steps to 5 %), and the Mohr–Coulomb fit φ' of the FE² biaxial study
with that cell (``fe2_biaxial_2x4_50g_phi25/table.json``, where it is). It places FE² against
plasticity; it is not a pass/fail check: N_q assumes a rigid-plastic, associated, non-softening
material and a fully developed mechanism, the FE² layer is granular (non-associated, softening),
at small strain, on coarse meshes, so its curve may still rise at s/B = 0.5.

Writes ``validation/results/footing_study[_quick]/``: ``table.md``, ``table.json``, ``curves.png``
(q/p0 against s/B for each mesh, with the two N_q) and each mesh's ``gamma_max``.

    /usr/bin/python3 validation/footing_study.py [--quick] [--meshes 6x4,12x8,24x16] [--workers 2] [--results DIR]
"""
import argparse
import json
import math
import os
import shutil
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import _common as C  # noqa: E402

SETTLEMENT_POINTS = (0.05, 0.1, 0.2, 0.3, 0.5)
#: budgets of the macro solver a stopped run is resumed with once (``--no-retry``: none); the
#: defaults are 6 cut-backs and 60 iterations while the cells follow at the smallest sub-step
RETRY = {"max_cutbacks": 8, "last_follow_iter": 200}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="30-grain cells, mesh 3x2, s/B = 0.05 in 5 steps")
    ap.add_argument("--meshes", default=None, help="comma-separated NXxNY (default 6x4,12x8,24x16)")
    ap.add_argument("--settlement", type=float, default=None, help="final s/B (default 0.5)")
    ap.add_argument("--steps", type=int, default=None, help="default 50")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--results", default=None, help="results folder (default validation/results/)")
    ap.add_argument("--no-retry", action="store_true",
                    help="leave stopped runs stopped (default: resume each once with " +
                    ", ".join(f"{k}={v}" for k, v in RETRY.items()) + ")")
    args = ap.parse_args(argv)
    q = args.quick
    meshes = (args.meshes or ("3x2" if q else "6x4,12x8,24x16")).split(",")
    grains = 30 if q else 50
    settlement = args.settlement or (0.05 if q else 0.5)
    steps = args.steps or (5 if q else 50)
    p0 = 2e5
    name = "footing_study_quick" if q else "footing_study"
    work = os.path.join(C.WORK, f"{name}_{grains}_{settlement:g}_{steps}")
    results = os.path.join(args.results or C.RESULTS, name)
    os.makedirs(results, exist_ok=True)

    import numpy as np

    from yade_fe2.elementtests import biaxial
    from yade_fe2.fe2.biaxial import GemFactory
    from yade_fe2.fe2.footing import prandtl_nq, run_footing

    t0 = time.perf_counter()
    factory = GemFactory(p0, grains=grains, seed=1)
    C.log(f"drained biaxial of the {grains}-grain cell at {p0 / 1e6:g} MPa (its peak friction angle)")
    cell = biaxial(factory.pack(0), 0.05, 50, options=None)
    peak = cell["curve"]["stress_ratio"][C.first_peak(cell["curve"])]
    phi_cell = math.degrees(math.asin((peak - 1) / (peak + 1)))
    refs = {f"the cell's biaxial peak, φ = {phi_cell:.1f}°": (phi_cell, prandtl_nq(phi_cell))}
    fit = os.path.join(C.RESULTS, "fe2_biaxial_2x4_50g_phi25", "table.json")
    if not q and os.path.exists(fit):
        with open(fit) as f:
            phi_fit = json.load(f)["fit"]["phi_deg"]
        refs[f"the FE² biaxial fit (2 × 4, 50-grain cells), φ' = {phi_fit:.1f}°"] = (phi_fit, prandtl_nq(phi_fit))

    runs = {}
    for mesh in meshes:
        out = os.path.join(work, mesh)
        C.log(f"FE² footing on {mesh} Q4, {grains}-grain cells, s/B = {settlement:g} in {steps} steps")
        curve, failure = C.fe2_case_run(out, factory, run_footing, retry=None if args.no_retry else RETRY,
                                        surcharge=p0, settlement=settlement,
                                        steps=steps, mesh=mesh, mode="processes" if args.workers > 1 else "serial",
                                        workers=args.workers, save_cells="none", vtk=False)
        runs[mesh] = {"curve": curve, "failure": failure, "out": out}
        src = os.path.join(out, "gamma_max.png")
        if os.path.exists(src):
            shutil.copy(src, os.path.join(results, f"gamma_max_{mesh}.png"))

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4.5))
    for mesh, r in runs.items():
        ax.plot(100 * r["curve"]["settlement_ratio"], r["curve"]["pressure_ratio"], "o-", ms=2, label=f"FE² {mesh} Q4")
    for (label, (_, nq)), style in zip(refs.items(), ("--", ":")):
        ax.axhline(nq, color="k", ls=style, lw=1, label=f"Prandtl N_q = {nq:.1f}: {label}")
    ax.set_xlabel("settlement s / B [%]")
    ax.set_ylabel("footing pressure / surcharge q / p0")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(os.path.join(results, "curves.png"), dpi=120)
    plt.close(fig)

    def at(c, sb):
        k = np.flatnonzero(np.isclose(c["settlement_ratio"], sb, rtol=1e-9, atol=1e-12))
        return float(c["pressure_ratio"][k[0]]) if len(k) else None

    points = [sb for sb in SETTLEMENT_POINTS if sb <= settlement + 1e-12]
    rows, record = [], {}
    for mesh, r in runs.items():
        c = r["curve"]
        k = int(np.argmax(c["pressure_ratio"]))
        counts = {"newton_iterations": int(np.sum(c["iterations"])), "wall_time": float(c["wall_time"][-1])}
        record[mesh] = {"max_pressure_ratio": float(c["pressure_ratio"][k]), "at": float(c["settlement_ratio"][k]),
                        "steps_done": len(c["step"]) - 1, "failure": r["failure"],
                        "pressure_ratio_at": {f"{sb:g}": at(c, sb) for sb in points},
                        "cells_apart": _cells_apart(r["out"], c), **counts}
        apart = record[mesh]["cells_apart"]
        rows.append([mesh, *["—" if at(c, sb) is None else f"{at(c, sb):.2f}" for sb in points], f"{c['pressure_ratio'][k]:.2f} ({100 * c['settlement_ratio'][k]:.0f} %)",
                     f"{len(c['step']) - 1} / {steps}",
                     "none" if not apart["steps"] else
                     f"{apart['max']} ({apart['steps']} steps, first at s/B = {100 * apart['first_settlement_ratio']:.0f} %)",
                     counts["newton_iterations"], f"{counts['wall_time']:.0f}"])
    ref_lines = [f"- Prandtl N_q = {nq:.2f} for {label}" for label, (_, nq) in refs.items()]
    lines = [f"# FE² strip footing against Prandtl's bearing capacity{' (quick)' if q else ''}", "",
             f"Rigid rough strip footing, half-width B = 1 cm, on a weightless 6 × 4 cm layer (half of the problem), "
             f"surcharge p0 = {p0 / 1e6:g} MPa, one {grains}-grain GEM cell (seed 1, packed at p0) at every Gauss "
             f"point, s/B = {settlement:g} in {steps} steps, cells to 1e-8, macro residual 1e-6; "
             f"{C.fe2_builds_text({m: r['out'] for m, r in runs.items()})}; {time.strftime('%Y-%m-%d %H:%M')}; "
             f"{C.runs_time_text([r['wall_time'] for r in record.values()], t0)}.", "",
             C.md_table(["mesh", *[f"q/p0 at s/B = {sb:g}" for sb in points], "largest q/p0 (at s/B)", "steps done",
                         "cells come apart: most at a step", "Newton iterations", "wall [s]"], rows), "",
             *[f"- {m} {C.fe2_retries(r['out'])}." for m, r in runs.items() if C.fe2_retries(r["out"])],
             *[f"- {m} stopped: {r['failure']}" for m, r in runs.items() if r["failure"]],
             f"- the cell's drained biaxial at p0: first peak σ1/σ3 = {peak:.4f}", *ref_lines, "",
             "Read: N_q is the limit load of a rigid-plastic, associated Mohr–Coulomb layer with the mechanism fully "
             "developed; the FE² layer's grains dilate less than an associated flow rule asks, soften past their peak "
             "and are solved at small strain on coarse meshes, so the comparison places FE² against plasticity and is "
             "not a pass/fail check. curves.png overlays the curves and the N_q; gamma_max_<mesh>.png shows each "
             "mesh's shear-strain field at its last step. Cells come apart: Gauss points whose cell has no load-bearing "
             "contact left (zero stress and tangent).", ""]
    with open(os.path.join(results, "table.md"), "w") as f:
        f.write("\n".join(lines))
    result = {"runs": record, "references": {k: {"phi_deg": v[0], "Nq": v[1]} for k, v in refs.items()},
              "cell_peak_stress_ratio": float(peak), "results": results}
    C.write_json(result, os.path.join(results, "table.json"))
    print("\n".join(lines))
    return result


def _cells_apart(out, curve):
    """:func:`_common.fe2_cells_apart` of a footing run: ``{"max", "steps", "first_settlement_ratio"}``
    (points without a load-bearing contact left)."""
    apart = C.fe2_cells_apart(out, {"step": curve["step"], "eyy": -curve["settlement_ratio"]})
    return {"max": apart["max"], "steps": apart["steps"], "first_settlement_ratio": apart["first_axial_strain"]}


if __name__ == "__main__":
    main()

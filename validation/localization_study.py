#!/usr/bin/python3
"""Loss of ellipticity of the cells' homogenized tangents in drained biaxial tests: when a GEM
cell first admits a shear band, and at which angle, against the peak and the classical angles.

    /usr/bin/python3 validation/localization_study.py [--quick] [--fresh] [--results DIR]

Each cell (full: 200 grains, seeds 1-5 at σ3 = 0.2 MPa and seed 1 at 0.3 and 0.4 MPa, 100 steps
to 10 %; quick: 50 grains, seeds 1-2 at 0.2 MPa, 30 steps to 3 %) is tested by
:func:`yade_fe2.elementtests.biaxial` (tol 1e-8), which applies
:func:`yade_fe2.localization.ellipticity` to the condensed tangent of every converged step
(acoustic tensor ``Q(n) = N D Nᵀ``; a band is admitted where ``min det Q <= 0``).

Per run: the first step whose tangent admits a band (axial strain, stress ratio against the first
peak), the share of steps that admit one up to and after the peak, the band angle to the σ3
(horizontal) direction at the first loss and its median over all losing steps, and the classical
angles from the curve at the first loss: Coulomb ``45 + φ_mob/2`` (``sin φ_mob = (R - 1)/(R + 1)``),
Roscoe ``45 + ψ/2`` (``sin ψ = -dε_v/dγ_max`` over ±2 steps, ``ε_v`` contraction positive) and
Arthur's mean of the two.

Outputs in validation/results/localization[_quick]/: ``table.md``, ``table.json``, and
``localization.png`` (stress ratio and ellipticity indicator against axial strain, and the band
angle of every losing step with the classical angles). GEM runs resume from checkpoints in
validation/work/ keyed by the solver build; ``--fresh`` recomputes them.
"""
import argparse
import math
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import _common as C  # noqa: E402


def run(cell, seed, s3, axial_strain, steps, work):
    from yade_fe2 import elementtests

    out = os.path.join(work, f"s{seed}_{s3:g}_{axial_strain:g}_{steps}")

    def progress(row):
        if row["step"] and row["step"] % 20 == 0:
            C.log(f"  seed {seed}, σ3 {s3 / 1e6:g} MPa: step {row['step']}/{row['total_steps']}, "
                  f"-eyy {100 * -row['eyy']:.2f} %, R {row['stress_ratio']:.4f}")

    C.log(f"GEM biaxial: {cell.n_grains} grains, seed {seed}, σ3 = {s3 / 1e6:g} MPa, {steps} steps to "
          f"{100 * axial_strain:g} % ...")
    res = elementtests.biaxial(cell, axial_strain, steps, lateral_stress=s3, out=out, progress=progress,
                               resume=True)
    return res["curve"], res["steps"], res["summary"]


def classical_angles(curve, k, half=2):
    """Coulomb, Roscoe and Arthur band angles [deg, to σ3] from the curve around row ``k``."""
    R = float(curve["stress_ratio"][k])
    phi = math.degrees(math.asin((R - 1.0) / (R + 1.0)))
    a, b = max(k - half, 0), min(k + half, len(curve["ev"]) - 1)
    dg = curve["gamma_max"][b] - curve["gamma_max"][a]
    sin_psi = -(curve["ev"][b] - curve["ev"][a]) / dg if dg > 0 else math.nan
    psi = math.degrees(math.asin(max(-1.0, min(1.0, sin_psi)))) if math.isfinite(sin_psi) else math.nan
    return {"phi_mob": phi, "psi": psi, "coulomb": 45 + phi / 2, "roscoe": 45 + psi / 2,
            "arthur": 45 + (phi + psi) / 4}


def analyse(curve, log, summary):
    ell = np.array([l["ellipticity"] for l in log])
    angle = np.array([l["band_angle"] for l in log])
    strain = C.axial(curve)
    kp = C.first_peak(curve)
    lost = ell <= 0
    pre, post = lost[:kp], lost[kp:]
    i = summary["ellipticity_lost_step"]
    out = {"peak_ratio": float(curve["stress_ratio"][kp]), "peak_strain": float(strain[kp]),
           "min_ellipticity": float(ell.min()), "lost_step": i,
           "lost_share_before_peak": float(pre.mean()) if pre.size else math.nan,
           "lost_share_after_peak": float(post.mean()) if post.size else math.nan,
           "median_band_angle": float(np.median(angle[lost])) if lost.any() else math.nan}
    if i is not None:
        out.update({"lost_strain": float(strain[i]), "lost_ratio": float(curve["stress_ratio"][i]),
                    "band_angle": float(summary["band_angle_at_loss"])})
        out.update(classical_angles(curve, i))
    return out


def plot(runs, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a1, a2, a3) = plt.subplots(3, 1, figsize=(7, 10), sharex=True)
    for n, (label, curve, log, res) in enumerate(runs):
        col = f"C{n}"
        e = 100 * C.axial(curve)
        ell = np.array([l["ellipticity"] for l in log])
        ang = np.array([l["band_angle"] for l in log])
        a1.plot(e, curve["stress_ratio"], "-", color=col, lw=1, label=label)
        a2.plot(e[1:], ell, "-", color=col, lw=0.8)
        lost = ell <= 0
        a3.plot(e[1:][lost], ang[lost], ".", color=col, ms=4)
        if res["lost_step"] is not None:
            a1.plot(100 * res["lost_strain"], res["lost_ratio"], "o", color=col, mfc="none")
            a3.plot(100 * res["lost_strain"], res["coulomb"], "^", color=col, mfc="none")
            a3.plot(100 * res["lost_strain"], res["roscoe"], "v", color=col, mfc="none")
    a2.axhline(0, color="k", lw=0.8)
    a1.set_ylabel("stress ratio σ1/σ3 (○ first loss)")
    a2.set_ylabel("ellipticity min det Q / max |det Q|")
    a2.set_ylim(-1, 1)
    a3.set_ylabel("band angle to σ3 [°] (△ Coulomb, ▽ Roscoe)")
    a3.set_xlabel("axial strain -εyy [%]")
    for a in (a1, a2, a3):
        a.grid(alpha=0.3)
    a1.legend(fontsize=7)
    a1.set_title("GEM drained biaxial: loss of ellipticity of the cell tangent")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="50 grains, seeds 1-2, 3 %% in 30 steps")
    ap.add_argument("--fresh", action="store_true", help="ignore cached GEM checkpoints")
    ap.add_argument("--results", default=C.RESULTS, help="results folder (default validation/results)")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    if args.quick:
        n, cases, axial_strain, steps = 50, [(1, 2e5), (2, 2e5)], 0.03, 30
    else:
        n, cases, axial_strain, steps = 200, [(s, 2e5) for s in (1, 2, 3, 4, 5)] + [(1, 3e5), (1, 4e5)], 0.10, 100
    name = "localization_quick" if args.quick else "localization"
    work = C.build_work_folder(name, args.fresh)
    results = os.path.join(args.results, name)
    os.makedirs(results, exist_ok=True)

    runs, rows, table = [], [], []
    for seed, s3 in cases:
        curve, log, summary = run(C.cached_cell(n, seed), seed, s3, axial_strain, steps, work)
        res = analyse(curve, log, summary)
        res.update({"seed": seed, "sigma3": s3, "wall_time": summary["wall_time"]})
        table.append(res)
        label = f"seed {seed}, σ3 {s3 / 1e6:g} MPa"
        runs.append((label, curve, log, res))
        lost = res["lost_step"] is not None
        rows.append([seed, f"{s3 / 1e6:g}", f"{res['peak_ratio']:.3f} ({100 * res['peak_strain']:.2f})",
                     f"{100 * res['lost_strain']:.2f}" if lost else "never",
                     f"{res['lost_ratio'] / res['peak_ratio']:.3f}" if lost else "—",
                     f"{100 * res['lost_share_before_peak']:.0f} / {100 * res['lost_share_after_peak']:.0f}",
                     C.fmt(res.get("band_angle"), ".1f"), C.fmt(res["median_band_angle"], ".1f"),
                     C.fmt(res.get("coulomb"), ".1f"), C.fmt(res.get("roscoe"), ".1f"),
                     C.fmt(res.get("arthur"), ".1f"), f"{res['min_ellipticity']:+.3f}"])
    plot(runs, os.path.join(results, "localization.png"))

    lost = [r for r in table if r["lost_step"] is not None]
    md = [f"# Loss of ellipticity of the GEM cell tangent in drained biaxial tests\n",
          f"{n}-grain cells packed at 0.2 MPa by YADE, drained biaxial to {100 * axial_strain:g} % in "
          f"{steps} steps, cells to 1e-8; every converged step's condensed tangent tested for a band "
          f"(min over normals of det Q ≤ 0, yade_fe2.localization). GEM build {C.solver_key()}; "
          f"{time.strftime('%Y-%m-%d %H:%M')}.\n",
          C.md_table(["seed", "σ3 [MPa]", "first peak σ1/σ3 (at %)", "first loss at ε_a [%]",
                      "σ1/σ3 there / peak", "steps lost up to / after the peak [%]", "band angle at loss [°]",
                      "median band angle of losing steps [°]", "Coulomb 45 + φ_mob/2 [°]", "Roscoe 45 + ψ/2 [°]",
                      "Arthur [°]", "min indicator"], rows), ""]
    if lost:
        md.append(
            f"Every run whose tangent lost ellipticity did so at {min(100 * r['lost_strain'] for r in lost):.2f}–"
            f"{max(100 * r['lost_strain'] for r in lost):.2f} % axial strain, at "
            f"{min(r['lost_ratio'] / r['peak_ratio'] for r in lost):.3f}–"
            f"{max(r['lost_ratio'] / r['peak_ratio'] for r in lost):.3f} of the first peak's stress ratio; "
            f"band angles at the first loss {min(r['band_angle'] for r in lost):.1f}–"
            f"{max(r['band_angle'] for r in lost):.1f}° to the σ3 direction. "
            f"{len(table) - len(lost)} of {len(table)} runs never lost it.\n")
    md.append("The tangent is the condensed one with the stick/slip status of the converged state held, so a "
              "step 'admits a band' when the cell, continued with those contacts, does; past the first loss "
              "the indicator hovers about zero and changes sign from step to step as contacts slip and stick "
              "(see localization.png), hence the shares of losing steps. Figures: localization.png.\n")
    text = "\n".join(md)
    with open(os.path.join(results, "table.md"), "w") as f:
        f.write(text)
    C.finish_study({"runs": table, "grains": n, "axial_strain": axial_strain, "steps": steps,
                    "solver": C.solver_key()}, os.path.join(results, "table.json"), text,
                   "localization_study.py", argv, t0)
    return {"runs": table, "results": results}


if __name__ == "__main__":
    main()

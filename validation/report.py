#!/usr/bin/python3
"""Regenerate the cell-level validation (paper §4) and write validation/REPORT.md.

    /usr/bin/python3 validation/report.py [--quick] [--all] [--out FILE]

Runs, in turn, structure_study.py, particle_count_study.py and spring_study.py (each resumable
from its caches in validation/work/, each runnable alone, progress on stderr), then writes the
report: per study its figures, its tables, and a table of each of the paper's numbers beside
ours with the difference and its cause. The results of the longer studies (gem_vs_dem.py,
undrained_study.py, cyclic_study.py, liquefaction_study.py, bench_cell.py, bench_fe2.py (also with the cells' solver options restart_first=false and
path_first=true), fe2_trial_profile.py (also on the whole path, with and without them),
grow_after_study.py, peer_study.py, fe2_biaxial_study.py, mesh_study.py,
specimen_dem_study.py, footing_study.py: :data:`EXISTING`) are included
by reference; ``--all`` reruns them first (hours). ``--quick --all`` reruns every one of them in
its own ``--quick`` mode instead (:data:`QUICK`), so that one command regenerates a quick report of
everything.

``--quick`` (about 1–2 minutes with the packings cached): N = 50, 100, 200 × 2 seeds, 3 spring
magnitudes and 3 ratios at 0.2 MPa; results in validation/results/*_quick/ and the report in
validation/results/REPORT_quick.md, so the full report is never overwritten.
"""
import argparse
import os
import subprocess
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import _common as C  # noqa: E402
import particle_count_study  # noqa: E402
import spring_study  # noqa: E402
import structure_study  # noqa: E402


def rel(path, start):
    return os.path.relpath(path, os.path.dirname(os.path.abspath(start)))


def pct(x, spec=".1f"):
    return C.fmt(100 * x, spec) + " %" if x is not None and np.isfinite(x) else "—"


def section_structure(res, report):
    s = res["summary"]
    ns = res["ns"]
    allc = res["cells"]
    e = C.mean_std([c["void_ratio"] for c in allc])
    z = C.mean_std([c["coordination"] for c in allc])
    z2 = C.mean_std([c["coordination_no_rattlers"] for c in allc])
    fab = C.mean_std([c["fabric_ratio"] for c in allc])
    big = str(max(ns))
    fab_big = s[big]["fabric_ratio"][0]
    fab_small = s[str(min(ns))]["fabric_ratio"][0]

    def iid(n):  # mean F1/F2 - 1 of Nc independent uniform directions: 2|mean of (cos 2θ, sin 2θ)|
        nc = np.mean([c["n_contacts"] for c in allc if c["N"] == n])
        return float(np.sqrt(np.pi / nc))

    iid_small, iid_big = iid(min(ns)), iid(max(ns))
    rows = [
        ["void ratio e", "≈ 0.17", f"{e[0]:.4f} ± {e[1]:.4f} (all {len(allc)} cells)", f"{e[0] - 0.17:+.4f}",
         "within the paper's rounding; a frictionless YADE compaction (packing_friction_deg = 0) gives the "
         "densest random packing of these disks, the same state the paper describes (checked: e of every N "
         "is in the table above)"],
        ["coordination Z", "≈ 4.2", f"{z[0]:.3f} ± {z[1]:.3f}; {z2[0]:.3f} without rattlers", f"{z[0] - 4.2:+.3f}",
         "Z counts every grain (rattlers included), as the paper's ≈ 4.2 seems to; without rattlers Z is higher "
         "by the rattler fraction (table: rattlers / N)"],
        ["fabric ratio F1/F2", "≈ 1.0", f"{fab[0]:.3f} ± {fab[1]:.3f}; {fab_small:.3f} at N = {min(ns)}, "
         f"{fab_big:.3f} at N = {big}", f"{fab[0] - 1:+.3f}",
         "a finite set of contacts is never exactly isotropic: the ratio goes to 1 as N grows "
         f"(N = {min(ns)}: {fab_small - 1:.3f} above 1, N = {big}: {fab_big - 1:.3f}); that is below the "
         f"{iid_small:.3f} / {iid_big:.3f} expected of as many independent random directions (√(π/Nc)), "
         "i.e. the packings are more isotropic than random sampling. The paper's ≈ 1.0 is a 1600-grain-like figure"],
    ]
    out = ["## 1. Cell structure at 0.2 MPa (paper Figs. 6–7)\n",
           f"`{res['command']}` — {res['wall_time']:.0f} s (packing included unless cached), {len(allc)} cells.\n",
           f"![structure]({rel(os.path.join(res['_dir'], 'structure.png'), report)})\n",
           structure_study.table({int(k): v for k, v in s.items()}, ns), "\n",
           "Paper against ours:\n",
           C.md_table(["quantity", "paper", "ours", "difference", "cause"], rows), "\n"]
    return "\n".join(out)


def section_particles(res, report, quick):
    st = {int(k): v for k, v in res["stats"].items()}
    ns = res["ns"]
    refs = res["references"]
    cn = res["curves_n"]
    cells = res["cells"]
    failed = [c for c in cells if c["failure"]]

    def get(n, q, key):
        return st[n][q][key] if n in st else float("nan")

    def mx(q, key, cond):
        v = [get(n, q, key) for n in ns if cond(n) and n != refs[q]]
        v = [x for x in v if np.isfinite(x)]
        return max(v) if v else float("nan")

    def counts(q):
        return ", ".join(f"{n}: {st[n][q]['n']}" for n in ns)

    n0 = min(ns)
    rows = [
        ["E: mean error at N = 50", "≈ 15 %", pct(get(n0, "young", "error")), f"reference N = {refs['young']}"],
        ["E: mean error, N ≥ 200", "< 10 %", pct(mx("young", "error", lambda n: n >= 200)), ""],
        ["E: CoV at N = 50", "≈ 5 %", pct(get(n0, "young", "cov")), ""],
        ["E: CoV falls with N", "yes", " → ".join(pct(get(n, "young", "cov")) for n in ns), ""],
        ["ν: mean error, all N", "< 10 %", pct(mx("poisson", "error", lambda n: True)), f"reference N = {refs['poisson']}"],
        ["ν: CoV, N ≤ 200", "≈ 15 %", " / ".join(pct(get(n, "poisson", "cov")) for n in ns if n <= 200), ""],
        ["ν: CoV, N ≥ 400", "≈ 10 %", " / ".join(pct(get(n, "poisson", "cov")) for n in ns if n >= 400) or "—", ""],
        ["σ1/σ3 at γmax 2 %: error", "≤ 1 % except N = 100",
         ", ".join(f"{n}: {pct(get(n, 'ratio', 'error'))}" for n in ns if n != refs["ratio"]),
         f"reference N = {refs['ratio']}; cells with a value per N: {counts('ratio')}"],
        ["σ1/σ3 at γmax 2 %: CoV, N ≥ 200", "≤ 5 %", pct(mx("ratio", "cov", lambda n: n >= 200)), ""],
        ["σ1/σ3 at γmax 1 % (not in the paper): error / CoV", "—",
         ", ".join(f"{n}: {pct(get(n, 'ratio1', 'error'))} / {pct(get(n, 'ratio1', 'cov'))}" for n in ns),
         f"reference N = {refs['ratio1']}; cells per N: {counts('ratio1')}"],
        ["E from the initial tangent: error / CoV per N", "(as E above)",
         ", ".join(f"{n}: {pct(get(n, 'young_tangent', 'error'))} / {pct(get(n, 'young_tangent', 'cov'))}" for n in ns),
         f"reference N = {refs['young_tangent']}; every cell has it (also those whose test failed early)"],
        ["ν from the initial tangent: error / CoV per N", "(as ν above)",
         ", ".join(f"{n}: {pct(get(n, 'poisson_tangent', 'error'))} / {pct(get(n, 'poisson_tangent', 'cov'))}" for n in ns),
         f"reference N = {refs['poisson_tangent']}"],
        [f"Fig. 8: the N = 1600 curves nearly the same", "yes",
         f"N = {cn} shown; CoV of σ1/σ3 at γmax 1 %: {pct(get(cn, 'ratio1', 'cov'))}, of E: {pct(get(cn, 'young', 'cov'))}",
         ""],
    ]
    notes = []
    if refs["ratio"] != max(ns):
        notes.append(f"- **The σ1/σ3 reference is N = {refs['ratio']}, not {max(ns)}**: " + (
            "quick mode stops at N = 200." if quick and max(ns) < 1600 else
            f"fewer than two N = {max(ns)} cells reached γmax = 2 % (GEM failures or the time cap, below)."))
    if failed:
        f0 = failed[0]
        notes.append(f"- **GEM failures**: {sum(c['failure']['where'] != 'time cap' for c in failed)} of {len(cells)} tests "
                     f"raised ConvergenceError and {sum(c['failure']['where'] == 'time cap' for c in failed)} hit the "
                     "time cap; they are in the per-cell table with the strain they reached (values that need more "
                     f"strain are —). E.g. N = {f0['N']} seed {f0['seed']}: {f0['failure']['message'][:400]}")
    out = ["## 2. Cell size: GEM drained biaxial at σ3 = 0.2 MPa (paper Figs. 8–12)\n",
           f"`{res['command']}` — {res['wall_time']:.0f} s; {res['steps']} steps to {100 * res['axial_strain']:g} % axial "
           f"strain, tol {res['tol']:g}, solver build {res['solver']}.\n",
           f"![curves]({rel(os.path.join(res['_dir'], f'curves_N{cn}.png'), report)})\n",
           f"![errors]({rel(os.path.join(res['_dir'], 'errors.png'), report)})\n"]
    with open(os.path.join(res["_dir"], "table.md")) as f:
        out.append(f.read().split("\n", 2)[2])
    out += ["Paper against ours:\n",
            C.md_table(["quantity", "paper", "ours", "note"], rows), "\n", *notes, ""]
    return "\n".join(out)


def section_springs(res, report):
    fit = res["fits"]
    slopes = ", ".join(f"{float(k) / 1e6:g} MPa: {v['slope']:.3f}" for k, v in fit["magnitude"].items())
    nus = ", ".join(f"{float(k) / 1e6:g} MPa: {100 * v['nu_spread']:.1f} %" for k, v in fit["magnitude"].items())
    nu_p = ", ".join(f"{float(k) / 1e6:g}: {v['nu_mean']:.3f}" for k, v in fit["magnitude"].items())
    lin = ", ".join(f"{float(k) / 1e6:g} MPa: b = {v['nu_slope_per_decade']:.3f}, R² = {v['r2']:.3f}"
                    for k, v in fit["ratio"].items())
    es = ", ".join(f"{float(k) / 1e6:g} MPa: {100 * v['E_spread']:.0f} %" for k, v in fit["ratio"].items())
    rows = [["E ∝ √(kn²+kt²) at kt/kn = 0.7 (log-log slope)", "1", slopes, ""],
            ["ν independent of the magnitude (spread)", "≈ 0", nus, ""],
            ["ν falls with σ3 (mean ν per σ3)", "yes", nu_p, ""],
            ["ν linear in log10(kt/kn), falling", "yes", lin, ""],
            ["E independent of kt/kn (spread over the ratios)", "≈ 0", es, ""]]
    out = ["## 3. Contact springs: one 200-grain cell (paper Figs. 13–14)\n",
           f"`{res['command']}` — {res['wall_time']:.0f} s. The cell (seed 1) is **repacked by YADE for every spring "
           "pair** (at 0.2 MPa, frictionless compaction, same seed), then consolidated by GEM to σ3: a packing with "
           "other springs has other overlaps, as the paper's own cells would.\n",
           f"![magnitude]({rel(os.path.join(res['_dir'], 'magnitude.png'), report)})\n",
           f"![ratio]({rel(os.path.join(res['_dir'], 'ratio.png'), report)})\n"]
    with open(os.path.join(res["_dir"], "table.md")) as f:
        out.append(f.read().split("\n", 2)[2])
    out += ["Paper against ours:\n", C.md_table(["claim", "paper", "ours", "note"], rows), ""]
    return "\n".join(out)


FINDINGS = """## Summary (written after reading the results; the tables below are generated)

- **Builds.** This file was made by `report.py` on GEM build 3d8d1a37ef (macro solver
  cd2be6b7e9, the hash of fe2/model.py; since the solver moved to fe2/solver.py the same code
  hashes 051eb49ca0, and 4e51d3ac09 since a resumed run may change its budgets, the same
  numerics), 2026-12-22, on an AMD EPYC machine with 2 cores. That build is ae9d55f2bf plus
  one rule: a strain-driven increment beyond `SolverOptions.max_increment` (0.5) is refused at
  once (`validation/MEASUREMENTS.md` §3). The cell-level studies (sections 1–3) were rerun on
  ae9d55f2bf, their packings made anew by YADE where the cache lacked them, and again on
  3d8d1a37ef: every figure of their tables is the previous report's (build 476a1fa467, on
  another machine) to the printed digits, wall times aside. Only last bits moved, where
  sums over contacts are now taken in order instead of through BLAS (`validation/MEASUREMENTS.md`,
  "The same bits on another machine").
- **Section 4, rerun on ae9d55f2bf:** every FE² study of `fe2_biaxial_study.py` but the two
  `--accept-tol` variants, the mesh studies (the identical-cell 8 × 16 run from its step 5 on
  3d8d1a37ef, after it stood in step 6 on ae9d55f2bf) and the new footing study. The macro systems are
  solved by KLU since the previous report, so the post-peak paths differ from its runs from
  the first step's last bits on. The 4 × 8 / 200-grain φ = 25° runs ran on a24195c25f, the same
  solver with another error message. The benchmarks (`bench_cell.py`, `bench_fe2.py`) ran on
  310e9b14cd and ba27e72d69, the same numerics; both again on 3d8d1a37ef. Rerun on
  3d8d1a37ef: `gem_vs_dem.py` (the GEM curves the same to the last bit as on d5cadb574f; the
  DEM curves moved by up to 0.57 % in σ1/σ3 before GEM's first peak and 41 % at a point past
  it, their round-off changed since the DEM servo's sums are taken in order), `localization_study.py` (every figure the same) and the
  new `undrained_study.py`, `cyclic_study.py` and `liquefaction_study.py`, `peer_study.py`, the trial profiles and
  `grow_after_study.py` (grow_after = 2 changes the time after the paths part by −12 %, +15 %
  and +91 % for seeds 1–3: it stays off); the 12 × 8 footing resumed from its stop. By
  reference from earlier builds: the `--accept-tol` variants (identical to the default run
  figure for figure on d5cadb574f) and `specimen_dem_study.py` (its FE² overlays are those runs
  of d5cadb574f). The audit of the FE² cells was rerun over this build's 29 run folders: no
  overlapping pair of grains without a contact among 637 888. The headers of the studies'
  tables give each one's build.
- **Structure** agrees with the paper: e = 0.174–0.179, Z = 4.21–4.22, fabric ratio 1.07 → 1.007.
- **Cell size.**
  - E and ν scatter less than in the paper, so our cells converge with N sooner:
    - E: CoV 5.6 % at N = 50 falling to 1.2 %; error 4.4 % at N = 50 (paper ≈ 15 %).
    - ν: CoV 2–10 % (paper ≈ 10–15 %).
  - The stress ratio at γmax = 2 % scatters more than in the paper: CoV 9.0, 3.5, 9.5, 4.1, 4.8
    and 3.0 % for N = 50 … 1600 (paper ≤ 5 % for N ≥ 200); errors against the N = 1600 mean 2–8 %
    (paper ≤ 1 %). It sits on the knee of the curve (γmax = 2 % is at 1.2–1.3 % axial strain,
    0.1–0.2 % before the peak), where one cell's slip event changes it by several %: N = 200,
    seed 4 gives 2.99 against 2.38–2.63 for the others. At γmax = 1 % the CoV is 0.9–7.1 %.
  - Step size: halving the 0.1 % step changed σ1/σ3 at γmax = 2 % by 0.019 % (N = 200, seed 1).
- **Springs.** The log-log slope of E against √(kn² + kt²) is 0.83–0.90, not 1. Checked cause:
  the cell is repacked at 0.2 MPa for each spring pair, and softer springs pack denser
  (kn × 0.25: e = 0.137, Z = 4.61; kn × 1: e = 0.183, Z = 4.25; kn × 4: e = 0.184, Z = 4.03), so
  E/kn falls from 1030 to 792 with Z (a re-consolidated single packing, not run, would isolate
  the pure scaling). E depends on kt/kn (× 2 from 0.1 to 1.0), against the paper's "hardly": an
  affine (Voigt) estimate for isotropic 2D contacts already gives E' ∝ kn (1 + α)/(3 + α) (× 1.41
  over that range) and ν = (1 − α)/4, so a strong dependence is expected; the paper's claim is
  not reproduced. ν falls linearly in log10(kt/kn) (R² = 0.96 / 0.94 at 0.2 / 0.4 MPa, 0.87 at
  0.1 MPa). At σ3 = 0.1 MPa (cells packed at 0.2 MPa and unloaded) E is lower and ν scattered
  (0.20–0.30); not investigated further.
- **FE² at the paper's cell size** (4 × 8 Q4, 200-grain cells, φ = 25°, 5 % in 20 steps): every
  run completes the 5 % and peaks before the end: q = 0.3404, 0.6140 and 0.7842 MPa at
  σ3 = 0.2, 0.3 and 0.4 MPa, φ' = 31.7° (paper 32.3°), c' = −0.024 MPa (paper 0.049);
  tan φ'/tan φ = 1.33 (paper 1.36, Caquot π/2 = 1.571). 1168, 462 and 383 Newton iterations;
  the cells follow stalled iterates in 50, 15 and 15 sub-steps (32, 5 and 5 at the smallest).
  q at 5 %: 0.263, 0.450 and 0.436 MPa. One cell at 0.2 MPa comes apart at 4.75 % (the tables'
  "cells come apart" column). With `--follow-tol 1e-2` the peaks are the same to 1e-4 MPa
  (0.3405, 0.6140, 0.7842), with 441, 200 and 233 Newton iterations and no following at the
  smallest sub-step. With φ = 15°: 0.2681, 0.4434 and 0.5931 MPa, φ' = 26.6° (paper 27.2°).
  On the coarse 2 × 4 mesh: φ' = 32.4° with 100-grain cells; with 50-grain cells (to 4 %)
  37.6° and 30.0° at φ = 25° and 15°. Small cells and a coarse mesh overestimate the strength
  (in the particle-count study the 50-grain seed-1 cell, the one these runs use at 0.2 MPa,
  reaches σ1/σ3 = 2.88 by 1.6 %, the 1600-grain cells 2.62 on average).
- **Mesh study** (50-grain cells, 4 % in 16 steps). Identical cells: peaks 0.762, 0.499, 0.430
  and 0.388 MPa from 1 × 2 to 8 × 16 (the first three at the last step: lower bounds); up to
  1 % the coarser meshes are within 0.7–6.4 % of the 8 × 16 curve. The 8 × 16 run stood in step
  6 on ae9d55f2bf: a diverging macro iterate asked cells for strain increments of 2–11, each
  taking up to 281 s. Resumed at step 5 on 3d8d1a37ef, which refuses increments beyond 0.5, it
  completes the 4 % (two increments refused, in steps 6 and 9; 1527 Newton iterations,
  q = 0.359 MPa at 4 %). Heterogeneous cells: peaks 0.699, 0.440, 0.414 and 0.377 MPa, every
  mesh completes the 4 % (8 × 16: 2 cells come apart from 3.25 %); up to 1 % within
  1.1–10.7 %. Past the peak the curve depends on the mesh, as the paper's unregularised model
  predicts.
- **A strip footing against plasticity** (footing_study.py, beyond the paper): a rigid rough
  footing pushed into a weightless layer under p0 = 0.2 MPa, 50-grain cells, s/B to 0.5. The
  footing pressure peaks at q/p0 = 21.7 (6 × 4 Q4) and 18.1 (12 × 8), both at s/B = 36 %, and
  14.5 (24 × 16, on 3d8d1a37ef: 6141 Newton iterations, 3734 s) at 30 %, falling to 7.7 at 39 %
  as cells come apart (42 of 1536 at most) and ending at 8.1. Prandtl's N_q for the cell's own peak friction angle (29.0°) is 16.5. The peak
  falls as the mesh is refined and the strain gathers under the footing's edge: the
  unregularised softening of the mesh study. The 12 × 8 run stopped in step 37 (s/B = 36 %:
  Newton did not converge at the smallest sub-step while the cells followed the iterates);
  resumed on 3d8d1a37ef with larger budgets (`max_cutbacks` 8, `last_follow_iter` 200) it took
  444 iterations in that step and completed: q/p0 = 8.69 at s/B = 0.5 (3614 Newton iterations,
  983 s). At s/B = 0.5 the three meshes give 11.75, 8.69 and 8.07.
- **Undrained (constant-volume) biaxial tests** (undrained_study.py, beyond the paper; 200-grain
  cells at 0.2 MPa, seeds 1–3, GEM in 100 steps to 5 %): on dense cells GEM and YADE DEM at
  I = 2.5e-5 agree in q to 0.59 % on average (1.42 % at most) up to 2 %, the cells dilating to
  p = 1.6–1.8 p0 there; GEM took 0.6–1.5 s, and DEM at the rate of the same accuracy up to 1 %
  (I = 4e-4, whose halving changes q by 0.53 %) about as long: 1.15 and 1.50 s on seed 1 in two
  runs, against GEM's 1.54 and 1.39 s. Loose cells (packed with contact friction 30°,
  e = 0.25–0.28) peak at q = 14–105 kPa and collapse; two of three liquefy in GEM (p → 0 at
  0.39 % and 1.49 %), and the DEM paths past the peak depend on the rate (at I = 1e-4 the same
  two liquefy, at 0.37 % and 2.95 %; at 2.5e-5 only one, at 3.45 %).
- **Cyclic undrained tests** (cyclic_study.py, beyond the paper; 200-grain cells at 0.2 MPa,
  40 GEM steps per cycle, DEM on seed 1 at I = 1e-4 and 2.5e-5). Dense cells, 3 cycles at
  ±0.001 … ±0.3 %: G/G_max falls to 0.57–0.61 and the damping rises to 7.7–9.3 % at γa = 0.6 %;
  GEM and DEM at 2.5e-5 agree on the first cycle's G/G_max to 0.20 % on average (0.46 % at most)
  and on its damping to 1 % from ±0.03 % up; at 160 GEM steps per cycle instead of 40 they
  move by at most 0.06 % and 0.43 %. In simple shear (γxy cycled at the same γa) G_max of seed
  1 is 20.08 MPa against 18.40 in axial shear (the cell's anisotropy), G/G_max falls alike, and
  GEM and DEM agree on it to 0.17 % on average (0.24 % at most). Below ±0.003–0.01 % (γa = 0.006–0.02 %, the
  threshold shear strain of sands is about 0.01 %) the damping stays under 0.1 % and no pore
  pressure builds up; where every contact sticks GEM's loop is the exact tangent's line (damping
  1e-7 %), while DEM's damping there (1.26 % at 1e-4, 0.32 % at 2.5e-5) is a rate effect. Loose
  cells, up to 20 cycles: by GEM seeds 1 and 2 liquefy at ±0.4 % in 5.0 and 8.0 cycles, seed 3
  (e = 0.276) in 1.68 at ±0.1 % and within its first cycle above; DEM liquefies seed 1 sooner
  (±0.4 %: 2.25 and 1.90 cycles; ±0.2 %: 10.2 and 10.8, where GEM reaches r_u = 0.29 in 20).
  GEM's count moves with its step size (±0.4 %: 5.0, 2.6, 4.2, 3.4 cycles at 40, 80, 160, 320
  steps per cycle) as DEM's with its rate: on loose 200-grain cells it is not a converged figure
  in either solver.
- **Liquefaction resistance** (liquefaction_study.py, beyond the paper; stress-controlled cyclic
  undrained tests, τ on a wave of CSR × p0 with every row on its target to 1e-6 p0, 200-grain
  cells at 0.2 MPa, 40 steps per cycle, up to 30 cycles). Dense cells (seeds 1–3) do not
  liquefy at CSR 0.2–0.4 (r_u ≤ 0.007). Loose seed 2 flows in 25.1, 14.6, 5.53 and 1.57 cycles
  at CSR 0.07, 0.08, 0.09 and 0.12 (none at 0.06; at 0.10 the test stops after 2.23 cycles on a
  jump of τ across its target too large to snap), at r_u = 0.53–0.69: flow liquefaction. Seed 3
  flows within 0.075–0.15 cycles from CSR 0.06 up; seed 1 lasts 30 cycles up to 0.10 at 40 steps
  per cycle but flows in 2.7 at 80. 5 of 33 runs have snaps, 6 in all (τ jumps across its
  target between two equilibria; at most 4.9e-3 p0 past it). YADE DEM along GEM's strain path
  meets GEM's targets to 0.5–1.5 % of τa in the first cycle on the dense seed-1 cell (6.8 % over
  30 cycles at CSR 0.4), but not on the loose one (10–38 %, DEM liquefying over 30 cycles where
  GEM does not): as in the strain-controlled tests, not a converged figure for loose cells.
  YADE DEM's own stress-controlled test (dem.cyclic_stress) gives the dense seed-1 cell's
  first-cycle γa to 0.5 % at CSR 0.2–0.4, and liquefies the loose cells far sooner: seed 2 in
  1.6–1.7 cycles at CSR 0.07–0.09 at both I = 1e-4 and 2.5e-5 (GEM 25.1, 14.6, 5.53), seed 1 at
  CSR 0.09 and 0.10 where GEM lasts 30 cycles. Dynamic collapses contract a loose cell more than
  collapses settled to the next static equilibrium.
- **Shear bands from the cells** (localization_study.py): the condensed tangent of a 200-grain
  cell loses ellipticity (the acoustic tensor min det Q reaches 0) at 1.28–2.02 % axial strain,
  at 0.89–1.00 of its first peak's stress ratio (7 tests: seeds 1–5 at 0.2 MPa, seed 1 at 0.3
  and 0.4 MPa), then hovers about zero; the band it admits lies at 48–61° to σ3 (median of the
  losing steps 49–54°), between Roscoe (48–52°) and Coulomb (57–61°), like the DEM specimen's
  bands (50°/56°; 46°/49° post-peak). In the FE² runs the first Gauss points lose it before
  every peak: the macro problem is then no longer elliptic there (unregularised, as the paper
  says).
- **Against a 5000-disk DEM specimen** at 0.2 MPa (specimen_dem_study.py, with the FE² runs of
  d5cadb574f): FE² at the paper's cell size follows it up to 1 % axial strain and peaks 9 %
  above it (10 % on this build: 0.3404 against 0.310 MPa), at 2.50 % against 1.40 %. Coarser
  FE² meshes overestimate the DEM peak more (1.37–1.65×). The DEM specimen forms an X of bands
  at 50°/56°; no FE² run forms a clear band (band contrast at most 1.82 against the DEM's 3.71).
- **Speed** (the goals are not met). A 200-grain GEM biaxial curve to 10 % (bench_cell.py,
  2026-12-21 23:50, a quiet machine) takes 1.80 s of solves against 0.61 s for the YADE DEM
  curve of the same pre-peak accuracy (I = 1.6e-3, whose halving changes σ1/σ3 by 0.72 % up to
  the peak): GEM is 3.0× slower (2.1–2.6× in runs at 17:23 and 18:21), against a goal of 10×
  faster. It takes 0.08 s to the first peak; past it every step meets rearrangements (481
  relaxation steps and 33 pseudo-transient iterations per step on average). The floor: 100
  steps of one Newton iteration each (1.52 ms with its factorization and the tangent) would
  take 0.15 s, 4.0× faster than that DEM run, so 10× is out of reach for this design. FE² against YADE FEMxDEM
  (bench_fe2.py, rerun 2026-12-22 00:49 on 3d8d1a37ef, the peer measured in the same run on its
  own reduced problem and cells): 22.8× faster on the reduced problem (16.9× on ba27e72d69 the
  evening before, with the same iterations), with our cells in equilibrium to 7e-9 against the
  peer's 0.027; extrapolated to the peer's 512 cells, 14.5× over the first 5 steps and
  **1.05× over its whole path of 100 steps to 10 %** (goal 20×): past the peak our step costs
  14× its pre-peak cost, the peer's does not grow. Where that time goes: the whole-path trial
  profile (fe2_trial_profile.py --path, rerun on 3d8d1a37ef: 2720 cell trials, 150 s): 7 % of
  the cell trials take 55 % of the cell time, each after two failing pseudo-transient
  continuations before the dissipative relaxation settles it. peer_study.py (2 × 2 mesh, 10
  steps, one process each, rerun): 22.7× faster per step.

"""


#: Results included by reference: (command, results file); ``--all`` reruns the commands.
EXISTING = (
    ("gem_vs_dem.py", ("gem_vs_dem", "table.md")),
    ("undrained_study.py", ("undrained_study", "table.md")),
    ("cyclic_study.py", ("cyclic_study", "table.md")),
    ("liquefaction_study.py", ("liquefaction_study", "table.md")),
    ("localization_study.py", ("localization", "table.md")),
    ("bench_cell.py", ("bench_cell.md",)),
    ("bench_fe2.py --quick", ("bench_fe2_quick.md",)),
    ("bench_fe2.py", ("bench_fe2.md",)),
    ("bench_fe2.py --no-peer --cell-option restart_first=false --cell-option path_first=true",
     ("bench_fe2_restart_first.False-path_first.True.md",)),
    ("fe2_trial_profile.py", ("fe2_trial_profile.md",)),
    ("fe2_trial_profile.py --path", ("fe2_trial_profile_path.md",)),
    ("fe2_trial_profile.py --path --cell-option restart_first=false --cell-option path_first=true",
     ("fe2_trial_profile_path_restart_first.False-path_first.True.md",)),
    ("grow_after_study.py", ("grow_after_study.md",)),
    ("peer_study.py", ("peer_study.md",)),
    ("fe2_biaxial_study.py --mesh 4x8 --grains 200 --steps 20", ("fe2_biaxial_4x8_200g_phi25", "table.md")),
    ("fe2_biaxial_study.py --mesh 4x8 --grains 200 --steps 20 --follow-tol 1e-2", ("fe2_biaxial_4x8_200g_phi25_follow0.01", "table.md")),
    ("fe2_biaxial_study.py --mesh 4x8 --grains 200 --steps 20 --accept-tol 1e-4", ("fe2_biaxial_4x8_200g_phi25_accept0.0001", "table.md")),
    ("fe2_biaxial_study.py --mesh 4x8 --grains 200 --steps 20 --accept-tol 1e-3 --workers 1", ("fe2_biaxial_4x8_200g_phi25_accept0.001", "table.md")),
    ("fe2_biaxial_study.py --mesh 4x8 --grains 200 --steps 20 --friction 15", ("fe2_biaxial_4x8_200g_phi15", "table.md")),
    ("fe2_biaxial_study.py --grains 100 --steps 20", ("fe2_biaxial_2x4_100g_phi25", "table.md")),
    ("fe2_biaxial_study.py --grains 50 --axial-strain 0.04 --steps 16 --friction 25", ("fe2_biaxial_2x4_50g_phi25", "table.md")),
    ("fe2_biaxial_study.py --grains 50 --axial-strain 0.04 --steps 16 --friction 15", ("fe2_biaxial_2x4_50g_phi15", "table.md")),
    ("mesh_study.py --meshes 1x2,2x4,4x8,8x16", ("mesh_study", "table.md")),
    ("mesh_study.py --heterogeneous --meshes 1x2,2x4,4x8,8x16", ("mesh_study_heterogeneous", "table.md")),
    ("specimen_dem_study.py", ("specimen_dem", "table.md")),
    ("footing_study.py", ("footing_study", "table.md")),
    ("audit_fe2_cells.py", ("audit_fe2_cells.md",)),
)


#: The same studies in their ``--quick`` modes (minutes in all): ``--quick --all`` reruns them.
QUICK = (
    ("gem_vs_dem.py --quick", ("gem_vs_dem_quick", "table.md")),
    ("undrained_study.py --quick", ("undrained_study_quick", "table.md")),
    ("cyclic_study.py --quick", ("cyclic_study_quick", "table.md")),
    ("liquefaction_study.py --quick", ("liquefaction_study_quick", "table.md")),
    ("localization_study.py --quick", ("localization_quick", "table.md")),
    ("bench_cell.py --quick", ("bench_cell_quick.md",)),
    ("bench_fe2.py --quick", ("bench_fe2_quick.md",)),
    ("fe2_trial_profile.py --quick", ("fe2_trial_profile_quick.md",)),
    ("grow_after_study.py --quick", ("grow_after_study_quick.md",)),
    ("peer_study.py --quick", ("peer_study_quick.md",)),
    ("fe2_biaxial_study.py --quick", ("fe2_biaxial_quick_phi25", "table.md")),
    ("mesh_study.py --quick", ("mesh_study_quick", "table.md")),
    ("specimen_dem_study.py --quick", ("specimen_dem_quick", "table.md")),
    ("footing_study.py --quick", ("footing_study_quick", "table.md")),
)


def section_existing(report, rerun, quick=False, failed=None):
    """Section 4: a line per study of :data:`EXISTING` (or :data:`QUICK`), rerun first if
    ``rerun``; a study whose rerun fails is marked so and its command added to ``failed``."""
    out = ["## 4. GEM against YADE DEM, the benchmarks and the FE² studies (existing results, by reference)\n"]
    for script, parts in QUICK if quick else EXISTING:
        path = os.path.join(C.RESULTS, *parts)
        if rerun:
            C.log(f"rerunning {script} ...")
            t = time.perf_counter()
            rc = subprocess.run([sys.executable, os.path.join(C.HERE, script.split()[0]), *script.split()[1:]]).returncode
            C.log(f"  {script}: exit code {rc}, {time.perf_counter() - t:.0f} s")
            if rc != 0:
                out.append(f"- `validation/{script}`: **the rerun failed (exit code {rc})**; the results below, if any, "
                           "are older")
                if failed is not None:
                    failed.append(script)
        if os.path.exists(path):
            with open(path) as f:
                text = f.read()
            # its own first line dates the run (a file's modification time is only its checkout's)
            first = [ln for ln in text.splitlines() if ln.strip() and not ln.startswith("#")][:1]
            out.append(f"- `validation/{script}` → [{rel(path, report)}]({rel(path, report)})"
                       f"{' (' + first[0] + ')' if first else ''}")
        else:
            out.append(f"- `validation/{script}`: no results at {rel(path, report)} (run it, or `report.py --all`)")
    return "\n".join(out) + "\n"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--all", action="store_true",
                    help="also rerun the studies of section 4 (EXISTING; with --quick their quick modes, QUICK)")
    ap.add_argument("--out", help="report file (default validation/REPORT.md, quick: results/REPORT_quick.md)")
    ap.add_argument("--results", help="results folder of the studies (default validation/results)")
    ap.add_argument("--structure-args", default="", help="extra arguments for structure_study.py")
    ap.add_argument("--particle-args", default="", help="extra arguments for particle_count_study.py")
    ap.add_argument("--spring-args", default="", help="extra arguments for spring_study.py")
    ap.add_argument("--solver", help="git commit of the solver (default HEAD; 'worktree': the tree as it is)")
    args = ap.parse_args(argv)
    solver = C.pin_solver(args.solver)
    report = args.out or (os.path.join(C.RESULTS, "REPORT_quick.md") if args.quick else os.path.join(C.HERE, "REPORT.md"))
    results = args.results or C.RESULTS
    q = ["--quick"] if args.quick else []
    sfx = "_quick" if args.quick else ""
    t0 = time.perf_counter()
    times = {}
    res = {}
    failed = []
    for name, mod, extra in (("structure_study", structure_study, args.structure_args),
                             ("particle_count_study", particle_count_study, args.particle_args),
                             ("spring_study", spring_study, args.spring_args)):
        d = os.path.join(results, name + sfx)
        C.log(f"== {name} ==")
        t = time.perf_counter()
        res[name] = mod.main(q + ["--out", d] + extra.split())
        res[name]["_dir"] = d
        times[name] = time.perf_counter() - t
    t = time.perf_counter()
    existing = section_existing(report, args.all, args.quick, failed)
    if args.all:
        times["the section-4 reruns"] = time.perf_counter() - t
    m = C.machine()
    cmd = "/usr/bin/python3 validation/report.py " + " ".join(argv if argv is not None else sys.argv[1:])
    head = [f"# Validation report{' (quick)' if args.quick else ''}: the paper's cell-level studies (§4)\n",
            f"Made by `{cmd.strip()}` (from the repository's root) on {m['date']}: {m['cores']} cores, load average "
            f"{m['load_1_5_15']} (1/5/15 min, at the end), OMP_NUM_THREADS={m['omp_threads']}, "
            f"GEM solver of commit {solver} (built privately under validation/work/solver_{solver}/, build hash {C.solver_key()}). Wall time {time.perf_counter() - t0:.0f} s "
            f"({', '.join(f'{k} {v:.0f} s' for k, v in times.items())}; cached packings and finished tests are reused "
            "from validation/work/, so a rerun only redoes what changed).\n",
            "Each study runs alone too: `/usr/bin/python3 validation/<study>.py [--quick]` (see its docstring).\n"]
    parts = head
    if FINDINGS and not args.quick:
        parts.append(FINDINGS)
    parts += [section_structure(res["structure_study"], report),
              section_particles(res["particle_count_study"], report, args.quick),
              section_springs(res["spring_study"], report),
              existing]
    os.makedirs(os.path.dirname(os.path.abspath(report)), exist_ok=True)
    with open(report + ".tmp", "w") as f:
        f.write("\n".join(parts))
    os.replace(report + ".tmp", report)
    C.log(f"report written: {report} ({time.perf_counter() - t0:.0f} s)")
    if failed:
        raise SystemExit(f"report.py: these studies failed (see their output above and the report): {', '.join(failed)}")
    return report


if __name__ == "__main__":
    main()

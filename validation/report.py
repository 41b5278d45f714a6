#!/usr/bin/python3
"""Regenerate the cell-level validation (paper §4) and write validation/REPORT.md.

    /usr/bin/python3 validation/report.py [--quick] [--all] [--out FILE]

Runs, in turn, structure_study.py, particle_count_study.py and spring_study.py (each resumable
from its caches in validation/work/, each runnable alone, progress on stderr), then writes the
report: per study its figures, its tables, and a table of each of the paper's numbers beside
ours with the difference and its cause. The results of the longer studies (gem_vs_dem.py,
bench_cell.py, bench_fe2.py (also with the cells' solver options restart_first=false and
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


FINDINGS = """## Summary of the full run (written after reading it; the tables below are generated)

- **The run.** `report.py --all` at commit 3db82f0 (GEM build d5cadb574f, macro solver
  2cf76f4a4a), in a clone of main, on 2026-12-21 02:23–02:56 UTC, with no other job on the
  machine: every study exited 0. It reran the benchmarks anew (bench_cell.py, bench_fe2.py and
  its `--quick` mode, peer_study.py) and the audit of the FE² cells, and found every other study's runs finished in
  its caches, made by that study's own full-mode run on the same build (2026-12-20 16:49 to
  2026-12-21 02:12; each study's header gives its date and wall time), so it only
  post-processed them: 1970 s in all, of which the benchmarks 1059 s, the DEM specimen 405 s
  (it consolidated its specimen again, that cache missing, to the same interior void ratio
  and coordination, and resumed its finished test) and the audit 192 s. Those runs took
  about 6 h of wall time together, so from nothing `report.py --all` takes about 6 h here.
  This file was then regenerated from its results by `report.py` with this summary.
- **This regeneration.** GEM build 476a1fa467 (commit b6202cf) adds two settings of the
  cells' solver, off by default: `restart_first=False` (the dissipative relaxation before the
  continuation from the committed state) and `path_first=True` (a repeated trial starts on the
  dissipative path where the trial before ended there). With the defaults it gives the results
  of 6c04c55600 (commit 908a628) and 92f401d57f (commit c9539b3) to the last bit, and those
  builds gave d5cadb574f's: 92f401d57f made the relaxation's force evaluation cheaper,
  6c04c55600 the dissipative relaxation's reference and the near list's layout. `report.py`
  reran the cell-level studies on 476a1fa467 (2026-12-21 12:24, with the packings cached),
  and every figure of sections 1–3 (the 30 particle-count curves, the spring and structure
  tables) is the same as d5cadb574f's to the last digit, wall times aside. The benchmarks of
  section 4 (bench_cell.py, bench_fe2.py and its `--quick` mode, peer_study.py, the new
  whole-path trial profile) were rerun on it (11:32–12:21), with the same iteration counts as
  on d5cadb574f; bench_fe2.py and the whole-path profile also with the two settings on. The
  pre-peak trial profile and the grow_after study are those of 6c04c55600 (the profile rerun
  on 476a1fa467 at 12:24, beside other work, gave the same counts). The other
  studies of section 4 are those of d5cadb574f; the later builds reproduce them to the last
  digit where checked: the 200-grain biaxial of bench_cell.py (compared array for array on
  476a1fa467) and the whole path of bench_fe2.py (18 cut-backs, 22 followed sub-steps) on
  6c04c55600 and 476a1fa467, the three 2 × 4 / 100-grain φ = 25° FE² runs (whose cells
  follow stalled iterates in 7 steps) on 6c04c55600, and the three 2 × 4 / 50-grain φ = 15°
  runs on 92f401d57f. The macro solver's option `grow_after` (cut-back sub-steps double again) and
  the two cell settings are off in every study. Regenerated once more on 476a1fa467 from the
  same caches (the time in this file's first line) for one sentence of section 4 (the two settings measured at
  the paper's cell size); every table the same.
- **Solver, cell-level studies.** They ran on GEM build d5cadb574f (2026-12-20: the cells'
  block LU, Newton going on past its first iterations while it converges; the numerics of
  af8e5f735d), with every packing made anew by YADE, and again on 92f401d57f (above).
  No test failed or reached the 120 s cap. That run took 1990 s on a machine shared with
  other studies: structure 1213 s (packing all 30 cells), particle count 487 s for its 30
  tests (316 s on fe27786b95, also shared), springs 290 s. Against
  the report of fe27786b95 the figures moved by at most 0.1 points (0.5 for ν from the initial
  tangent at N = 100, 7.9 → 8.4 % CoV), the structure not at all: the packings came out the
  same.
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
  - Step size: halving the 0.1 % step changed σ1/σ3 at γmax = 2 % by 0.019 % (N = 200, seed 1;
    this summary had said 0.08 %, from an older run).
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
- **Section 4 (by reference).** Every study below ran on GEM build d5cadb574f, the benchmarks
  on 476a1fa467 (the same results with its defaults); the FE² studies
  of fe2_biaxial_study.py with macro solver 2cf76f4a4a (its three rules at the smallest
  sub-step: following a collapsed cell, a larger following budget, the cap on a correction's
  strain change), the mesh studies resumed under session 17's versions of those rules (which act
  only where a run would have stopped). The machine's speed varies by up to 1.8× between
  hours (CPU steal: the peer's reduced step took 14.0 s at 14:27 and 24.9 s at 17:47 on
  2026-12-20), so the speed ratios below move with the hour; the iteration counts do not.
  - FE² at the paper's cell size (4 × 8 Q4, 200-grain cells, φ = 25°, 5 % in 20 steps): every
    run completes the 5 % and peaks before the end: q = 0.3386, 0.6141 and 0.7842 MPa at
    σ3 = 0.2, 0.3 and 0.4 MPa, φ' = 31.8° (paper 32.3°), c' = −0.025 MPa (paper 0.049);
    tan φ'/tan φ = 1.33 (paper 1.36, Caquot π/2 = 1.571). 497, 276 and 660 Newton iterations,
    47 min. Past the peak a Gauss point's cell has a slip cascade in one iterate and not in
    the next; the cells then follow the iterates (committed after each) from residuals up to
    1e-3, or 3e-2 at the smallest sub-step. At 0.4 MPa the cap on a correction's strain change
    scaled 3 corrections at the smallest sub-step, and q softens monotonically to 0.432 MPa at
    5 %. On af8e5f735d, without the cap, q had dropped to 0.299 MPa at 4 % and recovered to
    0.425 at 5 %: checked, the deformation had gathered into one element, whose cell dilated by
    5.1 % and came apart (no load-bearing contact, zero stress and tangent), and two steps later
    was back in contact. One cell at 0.2 MPa comes apart at 5 % on both builds (the tables'
    "cells come apart" column).
  - Its variants: `--follow-tol 1e-2` gives the same peaks with 330, 195 and 161 Newton
    iterations; at 0.3 MPa q drops from 0.459 to 0.243 MPa in the last step, where 3 cells come
    apart. `--accept-tol 1e-4` and `--accept-tol 1e-3` (one worker, 3867 s) are identical to the
    default run, figure for figure (497, 276, 660 iterations, 0 loose steps): the cells'
    following took every stalled iterate, so none was accepted.
  - With φ = 15° every run completes the 5 %: φ' = 26.7° (paper 27.2°). On the coarse 2 × 4
    mesh with 100-grain cells φ' = 32.3°; with 50-grain cells (to 4 %) 37.3° and 30.0° at φ = 25°
    and 15°: small cells and a coarse mesh overestimate the strength (in the particle-count
    study the 50-grain seed-1 cell, the one these runs use at 0.2 MPa, reaches σ1/σ3 = 2.88 by 1.6 %, the
    1600-grain cells 2.62 on average).
  - Mesh study (50-grain cells, 4 % in 16 steps). Identical cells: peaks 0.763, 0.511, 0.423
    and 0.387 MPa from 1 × 2 to 8 × 16 (the first three at the last step: lower bounds); the
    8 × 16 run completes the 4 % (q = 0.363 MPa at 4 %) with the cap on a correction's strain
    change; without it, a correction asked one cell for a strain increment of order 1 and the run stopped at
    λ = 0.990 of its last step. Heterogeneous cells: peaks 0.693, 0.439, 0.413 and 0.377 MPa
    from 1 × 2 to 8 × 16, every mesh completes the 4 % (4 × 8: one cell collapses, losing 0.25
    of its 0.59 MPa under a 1.5e-4 strain increment and not under 1.5e-5, and is followed;
    8 × 16: q = 0.296 MPa at 4 %, 8 cells come apart there). Up to 1 % the coarser meshes are
    within 0.7–9.6 % of the 8 × 16 curve (the 1 × 2 mesh the farthest); past the peak the
    curve depends on the mesh, as the paper's unregularised model predicts.
  - Shear bands from the cells (localization_study.py): the condensed tangent of a 200-grain
    cell loses ellipticity (the acoustic tensor min det Q reaches 0) at 1.28–2.02 % axial strain,
    at 0.89–1.00 of its first peak's stress ratio (7 tests: seeds 1–5 at 0.2 MPa, seed 1 at 0.3
    and 0.4 MPa), then hovers about zero; the band it admits lies at 48–61° to σ3 (median of the
    losing steps 49–54°), between Roscoe (48–52°) and Coulomb (57–61°), like the DEM specimen's
    bands (50°/56°; 46°/49° post-peak). In the FE² runs on 2 × 4 meshes the first Gauss points
    lose it at 1.0–2.75 %, before every peak, in up to 50–75 % of the specimen: the macro
    problem is then no longer elliptic there (unregularised, as the paper says). The macro Newton
    is not stopped by it: where it first cuts a step back (3 of the 9 2 × 4 runs, and the 4 × 8
    run of the mesh study), that comes 2–8 steps after the first loss.
  - The same FE² follows a 5000-disk DEM specimen at 0.2 MPa up to 1 % axial strain and peaks
    9 % above it, at 2.50 % against 1.40 % (specimen_dem/table.md; the DEM specimen rerun anew on
    2026-12-21, the same 102 555 steps and figures to the digit as on 2026-12-20). Coarser FE²
    meshes overestimate the DEM peak more (1.37–1.65×); 8 × 16 with 50-grain cells 1.25×, with
    random cells 0.377/0.310 = 1.22×. The DEM specimen forms an X of bands at 50°/56°; no FE²
    run forms a clear band: band contrast at most 1.82 (8 × 16, identical cells; 1.51 with random
    cells in the mesh study) against the DEM's 3.71, although their cells admit bands from
    0.75–1.25 % on. Past 2.5 % the 8 × 16 curve depends on the Newton iterates: the optional line search
    (--line-search 4) gave q = 0.326 against 0.284 MPa at 2.75 % on an earlier build. At 4 %, 8
    of its 512 random cells carry under 1 % of the largest stress: they have come apart (no
    load-bearing contact) where the specimen stretches and dilates. audit_fe2_cells.py checks
    the final cells of all 32 FE² runs kept for this report: no pair of overlapping grains
    without a contact among 871 844 (a direct search over image shifts). Points under 1 % of
    the largest stress appear only late past the peak, where cells come apart or nearly: point
    111 at 5 % in the 4 × 8 / 200-grain 0.2 MPa runs, 7 points at the last step of the
    `--follow-tol 1e-2` run at 0.3 MPa (3 of them come apart), and the heterogeneous 4 × 8 and
    8 × 16 runs.
  - Against the peer (YADE FEMxDEM), on the same reduced problem and the peer's own cells,
    before the peak: ours is 18.7× faster on 16 cells over 10 steps, one process each
    (peer_study.py), and 18.3× on 32 cells over 5 steps, two processes each (bench_fe2.py,
    12:09: 12.15 s against 0.66 s), with its cells in equilibrium to 7e-9 against the peer's
    0.027–0.14. Extrapolated to the peer's 512 cells, against the peer's step on the same machine
    (its reduced step × 16 = 194 s): 7.6× over the first 5 steps, but **0.59× over the peer's
    whole path (100 steps to 10 %)**: past the peak our step costs 13.0× its pre-peak cost (a
    1 × 1 run of the same cells, which completes the 100 steps in 360 s with 680 Newton
    iterations and 18 cut-backs, the same counts as on d5cadb574f), the peer's does not grow.
    Goal 20×. The whole-path trial profile (fe2_trial_profile.py --path) says where that time
    goes: 215 of its 2976 cell trials (7 %) take 57 % of the cell time, each after 398
    pseudo-transient iterations in two failing continuations before the dissipative
    relaxation settles it. With the cells' `restart_first=False` and `path_first=True` the
    profile's steps take 263.6 s against 449.8 s (run side by side), and bench_fe2.py's whole
    path 170 s against 360 s (run one after the other): 1.24× the peer over the whole path,
    with 737 Newton iterations and 6 cut-backs; the path parts from the default one at step 7
    (q −0.9 % there, +0.2 % at the peak), where a default trial needed the continuation from
    the committed state. They are not a general gain: at the paper's cell size with rough
    platens (4 × 8, 200-grain cells) both on took 1507 Newton iterations for 19 steps at
    0.2 MPa against the study's 442, and `restart_first=False` alone 793 against 497 at
    0.2 MPa and 861 against 660 at 0.4 MPa (251 against 276 at 0.3 MPa; README), so they stay
    off by default. On the default path the steps with cut-backs are the slowest
    (steps 82 and 52: 45 and 31 s): once a step is cut, its sub-steps keep that size to its end
    (29–30 sub-steps of about 2 Newton iterations each). With `grow_after` (off by default;
    README) the path takes 14–17 % fewer iterations and half the cut-backs, on another
    post-peak path from step 52, but no reliable time: steps 52–100 took 1.64–2.24 × steps
    1–51 with grow_after = 1, 2, 3 against 2.01 × without. Earlier runs of the benchmark gave
    11.7–16.6× on the reduced problem and 0.49–0.92× over the whole path against the peer
    measured then (its reduced step took 9.1–24.9 s in different hours).
  - A 200-grain GEM biaxial curve to 10 % (bench_cell.py) takes 2.1× as long as the DEM
    curve of the same pre-peak accuracy (I = 1.6e-3, whose halving changes σ1/σ3 by 0.72 % up
    to the peak), solver against solver: 2.30 s against 1.09 s on 2026-12-21 17:23 on another
    machine (310e9b14cd; the whole tests, rows and files included, 3.48 s against 1.65 s). The
    earlier figures compared GEM's solves with the DEM's time including its rows: 5.4 s against
    3.1 s at 11:52 on the studies' machine (1.7×; 2.6× like with like), 4.2 s against 2.9 s,
    1.5×, at 06:30 on 6c04c55600, 4.5 s against 1.8 s, 2.5×, at 04:06 on 92f401d57f.
    The counts are the same on all these builds (2845 iterations, 2651 pseudo-transient, 41111
    relaxation steps). GEM takes 0.33 s up to the first peak (2 %, 20 steps) and 5.1 s after
    it: past the peak every step meets rearrangements (481 relaxation steps and 33
    pseudo-transient iterations per step on average). With `restart_first=False` (seeds 1–3,
    a development run) the iterations fall from 2845, 2599, 3010 to 1960, 1889, 1441 but not
    the time measurably: a 200-grain continuation iteration is cheap. Goal: 10× faster than DEM.

"""


#: Results included by reference: (command, results file); ``--all`` reruns the commands.
EXISTING = (
    ("gem_vs_dem.py", ("gem_vs_dem", "table.md")),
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

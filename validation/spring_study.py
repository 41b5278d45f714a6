#!/usr/bin/python3
"""Contact springs (paper §4, Figs. 13–14): E and ν of one 200-grain cell against kn, kt.

    /usr/bin/python3 validation/spring_study.py [--quick] [--factors ...] [--ratios ...] [--sigma3 ...] [--out DIR]

Magnitude series: kt/kn = 0.7 fixed, kn = 5e4 N/m × 0.25, 0.5, 1, 2, 4 (quick: 0.5, 1, 2);
ratio series: kn = 5e4 N/m fixed, kt/kn = 0.1, 0.2, …, 1.0 (quick: 0.1, 0.3, 1.0); each at
σ3 = 0.1, 0.2, 0.4 MPa (quick: 0.2 MPa).

The cell is **repacked for every pair of springs** (seed 1, 200 grains, YADE at 0.2 MPa with
those springs, as the paper's own cells would be: a stiffer contact packs with smaller overlaps,
so the packing is part of what changes), then consolidated by GEM to σ3 and tested by a short
drained biaxial (:func:`yade_fe2.elementtests.biaxial`, 10 steps to 0.05 % axial strain, tol
1e-8): E and ν (plane-strain isotropic) from the initial slope over 0.025 %. Packings are cached
in validation/work/ and results in validation/work/springs_<solver build>/.

Checked against the paper: the log-log slope of E against √(kn² + kt²) (paper: 1, i.e. E ∝
√(kn² + kt²)) per σ3; the spread of ν over the magnitudes (paper: ν hardly depends on it); the
linear fit of ν against log10(kt/kn) (slope, R²; paper: linear, falling) and the spread of E
over kt/kn (paper: E hardly depends on it).

Outputs in validation/results/spring_study[_quick]/: ``results.json``, ``table.md``,
``magnitude.png`` (Fig. 13), ``ratio.png`` (Fig. 14).
"""
import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import _common as C  # noqa: E402

KN, RATIO0, N, SEED = 5e4, 0.7, 200, 1


def parse(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="3 magnitudes, 3 ratios, σ3 = 0.2 MPa")
    ap.add_argument("--factors", type=C.parse_floats, help="kn multipliers at kt/kn = 0.7")
    ap.add_argument("--ratios", type=C.parse_floats, help="kt/kn values at kn = 5e4 N/m")
    ap.add_argument("--sigma3", type=C.parse_floats, help="confining stresses [Pa]")
    ap.add_argument("--solver", help="git commit of the solver (default $VALIDATION_SOLVER or HEAD, built "
                    "privately under validation/work/; 'worktree': the working tree as it is)")
    ap.add_argument("--out")
    args = ap.parse_args(argv)
    args.factors = args.factors or ((0.5, 1.0, 2.0) if args.quick else (0.25, 0.5, 1.0, 2.0, 4.0))
    args.ratios = args.ratios or ((0.1, 0.3, 1.0) if args.quick else tuple(round(0.1 * k, 1) for k in range(1, 11)))
    args.sigma3 = args.sigma3 or ((2e5,) if args.quick else (1e5, 2e5, 4e5))
    args.out = args.out or os.path.join(C.RESULTS, "spring_study" + ("_quick" if args.quick else ""))
    return args


def run(kn, kt, s3, work):
    from yade_fe2 import elementtests
    from yade_fe2.cell import Material
    from yade_fe2.errors import ConvergenceError

    path = os.path.join(work, f"kn{kn:g}_kt{kt:g}_s3{s3:g}.json")
    done = C.read_json(path)
    if done is not None:
        return done
    cell = C.material_cell(N, SEED, Material(kn=kn, kt=kt))
    t0 = time.perf_counter()
    out = {"kn": kn, "kt": kt, "sigma3": s3, "failure": None}
    try:
        res = elementtests.biaxial(cell, 5e-4, 10, lateral_stress=s3, options={"tol": 1e-8})
        s = res["summary"]
        out.update(young=float(s["young"]), poisson=float(s["poisson"]),
                   young_tangent=float(s["young_tangent"]), poisson_tangent=float(s["poisson_tangent"]))
    except ConvergenceError as exc:
        out.update(young=float("nan"), poisson=float("nan"), failure=str(exc))
        C.log(f"  FAILED: {exc}")
    out["wall_time"] = time.perf_counter() - t0
    C.log(f"springs kn {kn:g} kt {kt:g} σ3 {s3 / 1e6:g} MPa: E = {out['young'] / 1e6:.4g} MPa, "
          f"ν = {out['poisson']:.4f} ({out['wall_time']:.1f} s)")
    C.write_json_atomic(out, path)
    return out


def fits(mag, rat, args):
    f = {"magnitude": {}, "ratio": {}}
    for s3 in args.sigma3:
        rows = [r for r in mag if r["sigma3"] == s3 and np.isfinite(r["young"])]
        k = np.array([np.hypot(r["kn"], r["kt"]) for r in rows])
        E = np.array([r["young"] for r in rows])
        nu = np.array([r["poisson"] for r in rows])
        if len(rows) >= 2:
            slope, icpt = np.polyfit(np.log10(k), np.log10(E), 1)
            f["magnitude"][str(s3)] = {"slope": float(slope), "nu_mean": float(nu.mean()),
                                       "nu_spread": float((nu.max() - nu.min()) / nu.mean()),
                                       "E_over_k": [float(x) for x in E / k]}
        rows = [r for r in rat if r["sigma3"] == s3 and np.isfinite(r["poisson"])]
        x = np.log10([r["kt"] / r["kn"] for r in rows])
        nu = np.array([r["poisson"] for r in rows])
        E = np.array([r["young"] for r in rows])
        if len(rows) >= 2:
            p = np.polyfit(x, nu, 1)
            pred = np.polyval(p, x)
            ss = float(np.sum((nu - nu.mean()) ** 2))
            f["ratio"][str(s3)] = {"nu_slope_per_decade": float(p[0]), "nu_at_ratio1": float(p[1]),
                                   "r2": 1 - float(np.sum((nu - pred) ** 2)) / ss if ss > 0 else float("nan"),
                                   "nu_monotone_falling": bool(np.all(np.diff(nu) < 0)),
                                   "E_min": float(E.min()), "E_max": float(E.max()),
                                   "E_spread": float((E.max() - E.min()) / E.mean())}
    return f


def tables(mag, rat, fit, args):
    out = ["### Magnitude (kt/kn = 0.7): E [MPa], ν\n"]
    head = ["kn [N/m]", "kt [N/m]", "√(kn²+kt²)"] + [f"E, ν at {s3 / 1e6:g} MPa" for s3 in args.sigma3]
    rows = []
    for fac in args.factors:
        kn, kt = KN * fac, KN * fac * RATIO0
        r = [f"{kn:g}", f"{kt:g}", f"{np.hypot(kn, kt):.4g}"]
        for s3 in args.sigma3:
            x = next(m for m in mag if m["kn"] == kn and m["sigma3"] == s3)
            r.append(f"{C.fmt(x['young'] / 1e6, '.2f')}, {C.fmt(x['poisson'], '.4f')}" + (" FAILED" if x["failure"] else ""))
        rows.append(r)
    out.append(C.md_table(head, rows))
    rows = [[f"{float(s3) / 1e6:g}", f"{v['slope']:.3f}", f"{v['nu_mean']:.4f}", f"{100 * v['nu_spread']:.1f} %"]
            for s3, v in fit["magnitude"].items()]
    out.append("\nlog-log fit E ∝ (√(kn²+kt²))^slope (paper: slope 1); ν over the magnitudes (paper: nearly constant)\n")
    out.append(C.md_table(["σ3 [MPa]", "slope", "mean ν", "ν spread (max−min)/mean"], rows))
    out.append("\n### Ratio (kn = 5e4 N/m): E [MPa], ν\n")
    head = ["kt/kn"] + [f"E, ν at {s3 / 1e6:g} MPa" for s3 in args.sigma3]
    rows = []
    for q in args.ratios:
        r = [f"{q:g}"]
        for s3 in args.sigma3:
            x = next(m for m in rat if abs(m["kt"] / m["kn"] - q) < 1e-9 and m["sigma3"] == s3)
            r.append(f"{C.fmt(x['young'] / 1e6, '.2f')}, {C.fmt(x['poisson'], '.4f')}" + (" FAILED" if x["failure"] else ""))
        rows.append(r)
    out.append(C.md_table(head, rows))
    rows = [[f"{float(s3) / 1e6:g}", f"{v['nu_slope_per_decade']:.4f}", f"{v['r2']:.4f}",
             "yes" if v["nu_monotone_falling"] else "no", f"{v['E_min'] / 1e6:.2f}–{v['E_max'] / 1e6:.2f}",
             f"{100 * v['E_spread']:.1f} %"] for s3, v in fit["ratio"].items()]
    out.append("\nν = a + b log10(kt/kn) (paper: linear, falling); E over kt/kn (paper: hardly depends)\n")
    out.append(C.md_table(["σ3 [MPa]", "b (per decade)", "R²", "ν falls monotonically", "E range [MPa]",
                           "E spread (max−min)/mean"], rows))
    return "\n".join(out)


def figures(mag, rat, args, outdir):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 3.8))
    for j, s3 in enumerate(args.sigma3):
        rows = [r for r in mag if r["sigma3"] == s3]
        k = np.array([np.hypot(r["kn"], r["kt"]) for r in rows])
        E = np.array([r["young"] for r in rows]) / 1e6
        a1.loglog(k, E, "o-", color=f"C{j}", label=f"σ3 = {s3 / 1e6:g} MPa")
        a2.semilogx(k, [r["poisson"] for r in rows], "o-", color=f"C{j}")
    k = np.array([np.hypot(KN * f, KN * f * RATIO0) for f in args.factors])
    ref = [r["young"] for r in mag if r["sigma3"] == args.sigma3[0] and r["kn"] == KN * args.factors[0]][0] / 1e6
    a1.loglog(k, ref * k / k[0], "k:", label="∝ √(kn²+kt²)")
    a1.set_xlabel("√(kn² + kt²) [N/m]"); a1.set_ylabel("E [MPa]"); a1.legend(fontsize=7)
    a2.set_xlabel("√(kn² + kt²) [N/m]"); a2.set_ylabel("ν")
    fig.suptitle("200-grain cell (seed 1, repacked per spring pair), kt/kn = 0.7 (paper Fig. 13)", fontsize=9)
    fig.tight_layout(); fig.savefig(os.path.join(outdir, "magnitude.png"), dpi=120); plt.close(fig)

    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 3.8))
    for j, s3 in enumerate(args.sigma3):
        rows = [r for r in rat if r["sigma3"] == s3]
        q = [r["kt"] / r["kn"] for r in rows]
        a1.semilogx(q, [r["young"] / 1e6 for r in rows], "o-", color=f"C{j}", label=f"σ3 = {s3 / 1e6:g} MPa")
        a2.semilogx(q, [r["poisson"] for r in rows], "o-", color=f"C{j}")
    a1.set_xlabel("kt/kn"); a1.set_ylabel("E [MPa]"); a1.legend(fontsize=7); a1.set_ylim(bottom=0)
    a2.set_xlabel("kt/kn (log scale)"); a2.set_ylabel("ν")
    fig.suptitle("200-grain cell (seed 1, repacked per spring pair), kn = 5e4 N/m (paper Fig. 14)", fontsize=9)
    fig.tight_layout(); fig.savefig(os.path.join(outdir, "ratio.png"), dpi=120); plt.close(fig)


def main(argv=None):
    args = parse(argv)
    C.pin_solver(args.solver)
    work = os.path.join(C.WORK, f"springs_{C.solver_key()}")
    os.makedirs(work, exist_ok=True)
    os.makedirs(args.out, exist_ok=True)
    t0 = time.perf_counter()
    mag = [run(KN * f, KN * f * RATIO0, s3, work) for f in args.factors for s3 in args.sigma3]
    rat = [run(KN, KN * q, s3, work) for q in args.ratios for s3 in args.sigma3]
    fit = fits(mag, rat, args)
    md = tables(mag, rat, fit, args)
    with open(os.path.join(args.out, "table.md"), "w") as f:
        f.write(f"# Contact springs: one 200-grain cell (seed 1), repacked per spring pair\n\n{md}\n")
    figures(mag, rat, args, args.out)
    result = {"factors": list(args.factors), "ratios": list(args.ratios), "sigma3": list(args.sigma3),
              "magnitude": mag, "ratio": rat, "fits": fit, "repacked": True, "solver": C.solver_key()}
    return C.finish_study(result, os.path.join(args.out, "results.json"), md, "spring_study.py", argv, t0)


if __name__ == "__main__":
    main()

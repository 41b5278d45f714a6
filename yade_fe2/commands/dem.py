"""``yade-fe2 dem biaxial``, ``yade-fe2 dem undrained`` and ``yade-fe2 dem cyclic``: drained,
undrained (constant-volume) biaxial tests and cyclic undrained tests (axial or simple shear) of
a cell with YADE's dynamic DEM (the reference curves of GEM's ``yade-fe2 cell``).

Example: ``yade-fe2 dem biaxial --cell cell.npz --axial-strain 0.10 --records 100 --out dem --json``
writes ``dem/dem_biaxial.csv`` (the columns of :data:`yade_fe2.curves.COLUMNS`),
``dem/dem_biaxial.png`` (stress ratio and volumetric strain against axial strain) and
``dem/dem_biaxial.json`` (the summary also printed with ``--json``); ``dem undrained`` writes
``dem_undrained.*`` (the PNG: q against axial strain, and the stress path q against p);
``dem cyclic`` writes ``dem_cyclic.*`` and ``dem_cyclic_cycles.csv`` (one row per cycle);
``dem cyclic --replay gem/gem_cyclic_stress.csv`` drives DEM through the strains of a GEM
cyclic curve (a stress-controlled test's) and reports how far its shear stress is from GEM's;
``dem cyclic --stress-ratio 0.1`` is the stress-controlled test (``dem_cyclic_stress.*``).
"""
import json
import os

from ..cli import add_json_flag
from ..errors import InputError


def add_parser(sub):
    p = sub.add_parser("dem", help="reference element tests of a cell with YADE's dynamic DEM",
                       description="Element tests of a periodic cell with YADE's dynamic DEM.")
    dsub = p.add_subparsers(dest="dem_command", required=True, metavar="TEST")
    b = dsub.add_parser(
        "biaxial", help="drained biaxial test: σxx held, εyy driven compressive, σxy = 0",
        description="Drained biaxial test of a cell with YADE's dynamic DEM: σxx held at the lateral "
        "stress and σxy at 0 by a servo on the cell, εyy driven compressive at a quasi-static rate.",
    )
    _common(b)
    _monotonic(b)
    b.add_argument("--lateral-stress", type=float, default=None, metavar="PA",
                   help="confining stress σ3 [Pa], compression positive (default: the cell's -σxx)")
    b.set_defaults(run=run_biaxial)
    u = dsub.add_parser(
        "undrained", help="undrained (constant-volume) biaxial test: εyy driven compressive, area held",
        description="Undrained (constant-volume) biaxial test of a cell with YADE's dynamic DEM: isotropic "
        "consolidation to p0, then εyy driven compressive at a quasi-static rate with the cell's velocity "
        "gradient diag(-Lyy, Lyy) (area held, γxy = 0).",
    )
    _common(u)
    _monotonic(u)
    _pressure(u)
    u.set_defaults(run=run_undrained)
    c = dsub.add_parser(
        "cyclic", help="cyclic undrained (constant-volume) test: εyy (or γxy) cycled, area held",
        description="Strain-controlled cyclic undrained test of a cell with YADE's dynamic DEM: "
        "isotropic consolidation to p0, then εyy cycled 0 -> -a -> +a -> 0 at a constant rate with the area "
        "held and γxy = 0 (or, with --shear simple, γxy cycled at constant area); shear modulus, damping and "
        "pore pressure ratio cycle by cycle.",
    )
    _common(c)
    cyclic_options(c, "--points-per-cycle", "rows of the curve per cycle", stress=True)
    _pressure(c)
    c.add_argument("--replay", default=None, metavar="GEM_CSV",
                   help="drive εyy (or γxy) through the rows of a GEM cyclic curve instead (e.g. gem_cyclic_stress.csv "
                   "of a stress-controlled test; --points-per-cycle its steps per cycle, p0 its first row's): DEM's "
                   "shear stress against GEM's on the same packing")
    c.set_defaults(run=run_cyclic)


def _common(p):
    p.add_argument("--cell", required=True, help="cell file (.npz, from yade-fe2 pack)")
    p.add_argument("--strain-rate", type=float, default=None, metavar="R",
                   help="axial strain rate [1/s] (default: from --inertial-number)")
    p.add_argument("--inertial-number", type=float, default=1e-4,
                   help="inertial number I = rate·d·sqrt(ρ/p) of the default rate (default 1e-4)")
    p.add_argument("--damping", type=float, default=0.2, help="Cundall's local damping (default 0.2)")
    p.add_argument("--out", default=".", metavar="DIR", help="output folder (default: the current one)")
    add_json_flag(p)


def _monotonic(p):
    p.add_argument("--axial-strain", type=float, default=0.10, help="final axial strain -εyy (default 0.10)")
    p.add_argument("--records", type=int, default=100, help="rows of the curve, dense at small strain (default 100)")


def _pressure(p):
    p.add_argument("--pressure", type=float, default=None, metavar="PA",
                   help="initial isotropic pressure p0 [Pa], compression positive (default: the cell's mean stress)")


def cyclic_options(p, per, per_help, stress=False):
    """The options of a cyclic test (GEM's ``cell cyclic``, DEM's ``dem cyclic``); ``per`` names
    the points per cycle (``--steps-per-cycle``, ``--points-per-cycle``). ``stress``: also the
    stress control's ``--stress-ratio`` and ``--strain-limit`` (GEM), with ``--amplitude`` then
    None unless given."""
    p.add_argument("--shear", choices=("axial", "simple"), default="axial",
                   help="axial: εyy cycled with the area held (the 2D cyclic triaxial test); simple: γxy cycled "
                   "(cyclic simple shear) (default axial)")
    p.add_argument("--amplitude", type=float, default=None if stress else 1e-3,
                   help="amplitude of the driven strain, -εyy or γxy (default 1e-3)")
    if stress:
        p.add_argument("--stress-ratio", type=float, default=None, metavar="CSR",
                       help="stress control instead: the shear stress τ cycled at the cyclic stress ratio "
                       "τa/p0 = CSR (τ = (σxx - σyy)/2 or σxy), the driven strain solved for it every step")
        p.add_argument("--strain-limit", type=float, default=0.05,
                       help="with --stress-ratio: double amplitude of the driven strain at liquefaction (default 0.05)")
    p.add_argument("--cycles", type=int, default=10, help="number of cycles (default 10)")
    p.add_argument(per, type=int, default=40, help=f"{per_help}, a multiple of 4 (default 40)")
    p.add_argument("--no-stop", action="store_true",
                   help="go on after liquefaction (p <= 5 %% of p0), which otherwise ends the test")


def stress_controlled(args):
    """Whether a cyclic command is stress-controlled (``--stress-ratio`` given); refuses
    ``--amplitude`` beside it."""
    if args.stress_ratio is None:
        return False
    if args.amplitude is not None:
        raise InputError("give --amplitude (strain control) or --stress-ratio (stress control), not both")
    return True


def plot_biaxial(curve, path, title=""):
    """Save a two-panel PNG: stress ratio and ev against axial strain [%]."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ea = -100.0 * curve["eyy"]
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(6, 7), sharex=True)
    ax1.plot(ea, curve["stress_ratio"], "-", lw=1.2)
    ax1.set_ylabel("stress ratio σ1/σ3")
    ax1.grid(alpha=0.3)
    ax2.plot(ea, 100.0 * curve["ev"], "-", lw=1.2, color="C1")
    ax2.set_ylabel("volumetric strain εv = 1 - A/A0 [%]")
    ax2.set_xlabel("axial strain -εyy [%]")
    ax2.grid(alpha=0.3)
    if title:
        ax1.set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _prepare(args, test):
    from ..cell import Cell

    cell = Cell.load(args.cell)
    if not os.path.isdir(args.out):
        try:
            os.makedirs(args.out)
        except OSError as exc:
            raise InputError(f"cannot create the output folder {args.out!r}: {exc}") from exc
    base = os.path.join(args.out, f"dem_{test}")
    return cell, base + ".csv", base + ".png", base + ".json"


def _finish(args, s, csv, png, path):
    summary = dict(s, cell=os.path.abspath(args.cell), csv=os.path.abspath(csv), png=os.path.abspath(png))
    with open(path, "w") as f:
        json.dump(summary, f, indent=1)
    return summary


def run_biaxial(args):
    from .. import dem

    cell, csv, png, path = _prepare(args, "biaxial")
    res = dem.biaxial(cell, axial_strain=args.axial_strain, lateral_stress=args.lateral_stress,
                      strain_rate=args.strain_rate, inertial_number=args.inertial_number,
                      damping=args.damping, n_records=args.records, out=csv)
    s = res["summary"]
    plot_biaxial(res["curve"], png, title=f"DEM biaxial, {cell.n_grains} grains, σ3 = {s['lateral_stress'] / 1e6:.3g} MPa")
    if not args.json:
        print(f"DEM biaxial of {cell.n_grains} grains to {args.axial_strain:g} axial strain: "
              f"{s['dem_steps']} steps in {s['wall_time']:.1f} s (I = {s['inertial_number']:.2g})")
        print(f"  E = {s['young'] / 1e6:.4g} MPa, ν = {s['poisson']:.3f}, peak σ1/σ3 = {s['peak_stress_ratio']:.3f} "
              f"(φ = {s['peak_friction_deg']:.1f}°) at {100 * s['peak_axial_strain']:.2f} %  -> {csv}, {png}")
    return _finish(args, s, csv, png, path)


def run_undrained(args):
    from .. import dem
    from ..elementtests import plot_undrained

    cell, csv, png, path = _prepare(args, "undrained")
    res = dem.undrained(cell, axial_strain=args.axial_strain, pressure=args.pressure, strain_rate=args.strain_rate,
                        inertial_number=args.inertial_number, damping=args.damping, n_records=args.records, out=csv)
    s = res["summary"]
    plot_undrained(res["curve"], png, f"DEM undrained biaxial, {cell.n_grains} grains, p0 = {s['pressure'] / 1e6:.3g} MPa")
    if not args.json:
        print(f"DEM undrained biaxial of {cell.n_grains} grains to {args.axial_strain:g} axial strain: "
              f"{s['dem_steps']} steps in {s['wall_time']:.1f} s (I = {s['inertial_number']:.2g})")
        print("  " + undrained_line(s) + f"  -> {csv}, {png}")
    return _finish(args, s, csv, png, path)


def run_cyclic(args):
    from .. import dem

    if args.replay:
        return _run_replay(args)
    if stress_controlled(args):
        return _run_cyclic_stress(args)
    amplitude = 1e-3 if args.amplitude is None else args.amplitude
    cell, csv, png, path = _prepare(args, "cyclic")
    res = dem.cyclic(cell, amplitude=amplitude, cycles=args.cycles, points_per_cycle=args.points_per_cycle,
                     pressure=args.pressure, strain_rate=args.strain_rate, inertial_number=args.inertial_number,
                     damping=args.damping, stop_at_liquefaction=not args.no_stop, shear=args.shear, out=csv)
    s = res["summary"]
    cycles_csv = _cyclic_files(args, res, png, f"DEM cyclic undrained ({args.shear} shear), {cell.n_grains} grains, "
                               f"p0 = {s['pressure'] / 1e6:.3g} MPa, ±{100 * amplitude:.3g} %")
    if not args.json:
        print(f"DEM cyclic undrained ({args.shear} shear) of {cell.n_grains} grains, ±{amplitude:g}: "
              f"{s['dem_steps']} steps in {s['wall_time']:.1f} s (I = {s['inertial_number']:.2g})")
        print("  " + cyclic_line(s) + f"  -> {csv}, {cycles_csv}, {png}")
    return dict(_finish(args, s, csv, png, path), cycles_csv=os.path.abspath(cycles_csv))


def _run_cyclic_stress(args):
    from .. import dem

    cell, csv, png, path = _prepare(args, "cyclic_stress")
    res = dem.cyclic_stress(cell, args.stress_ratio, args.cycles, args.points_per_cycle, args.pressure,
                            args.strain_rate, inertial_number=args.inertial_number, damping=args.damping,
                            strain_limit=args.strain_limit, stop_at_liquefaction=not args.no_stop, shear=args.shear,
                            out=csv)
    s = res["summary"]
    cycles_csv = _cyclic_files(args, res, png, f"DEM stress-controlled cyclic undrained ({args.shear} shear), "
                               f"{cell.n_grains} grains, p0 = {s['pressure'] / 1e6:.3g} MPa, τa/p0 = {args.stress_ratio:g}",
                               "dem_cyclic_stress_cycles.csv")
    if not args.json:
        crit = s["liquefaction_criterion"]
        print(f"DEM stress-controlled cyclic undrained ({args.shear} shear) of {cell.n_grains} grains, τa/p0 = "
              f"{args.stress_ratio:g}: {s['dem_steps']} steps in {s['wall_time']:.1f} s (I = {s['inertial_number']:.2g})")
        print("  " + cyclic_line(s) + "; " + (f"liquefaction ({crit}) at N_L = {s['liquefaction_cycle']:.3f} cycles"
                                              if crit else "no liquefaction") + f"  -> {csv}, {cycles_csv}, {png}")
    return dict(_finish(args, s, csv, png, path), cycles_csv=os.path.abspath(cycles_csv))


def _cyclic_files(args, res, png, title, name="dem_cyclic_cycles.csv"):
    """The per-cycle CSV and the PNG of a DEM cyclic run; returns the CSV's path."""
    from ..elementtests import plot_cyclic, write_cycles

    cycles_csv = os.path.join(args.out, name)
    write_cycles(res["summary"]["cycles"], cycles_csv)
    plot_cyclic(res["curve"], args.points_per_cycle, png, title, args.shear)
    return cycles_csv


def _run_replay(args):
    """``dem cyclic --replay``: DEM along the driven strains of a GEM cyclic curve, its per-cycle
    figures, and the largest difference of τ from GEM's at the same rows."""
    import numpy as np

    from .. import curves, dem

    if not os.path.isfile(args.replay):
        raise InputError(f"--replay: no GEM curve {args.replay!r} (a gem_cyclic*.csv of yade-fe2 cell cyclic)")
    gem = curves.read_curve(args.replay)
    cell, csv, png, path = _prepare(args, "cyclic")
    pressure = args.pressure if args.pressure is not None else float(gem["p"][0])
    res = dem.constant_volume_path(cell, gem["eyy" if args.shear == "axial" else "gxy"], pressure,
                                   strain_rate=args.strain_rate, inertial_number=args.inertial_number,
                                   damping=args.damping, shear=args.shear, out=csv)
    s = res["summary"]
    s.update(curves.cyclic_summary(res["curve"], args.points_per_cycle, shear=args.shear))
    tau = [curves.cyclic_shear(c, args.shear)[0] for c in (gem, res["curve"])]
    s["replay"] = {"gem_curve": os.path.abspath(args.replay),
                   "max_tau_difference": float(np.max(np.abs(tau[1] - tau[0]))),
                   "max_tau_difference_relative": float(np.max(np.abs(tau[1] - tau[0])) / np.max(np.abs(tau[0])))}
    cycles_csv = _cyclic_files(args, res, png, f"DEM along GEM's strain path ({args.shear} shear), "
                               f"{cell.n_grains} grains, p0 = {pressure / 1e6:.3g} MPa")
    if not args.json:
        print(f"DEM cyclic undrained ({args.shear} shear) of {cell.n_grains} grains along the {len(tau[0]) - 1} rows "
              f"of {args.replay}: {s['dem_steps']} steps in {s['wall_time']:.1f} s (I = {s['inertial_number']:.2g})")
        print(f"  τ differs from GEM's by {s['replay']['max_tau_difference']:.4g} Pa at most "
              f"({100 * s['replay']['max_tau_difference_relative']:.3g} % of its largest); " + cyclic_line(s)
              + f"  -> {csv}, {cycles_csv}, {png}")
    return dict(_finish(args, s, csv, png, path), cycles_csv=os.path.abspath(cycles_csv))


def cyclic_line(s):
    """One line of a cyclic summary's figures (GEM's or DEM's)."""
    c = s["cycles"]
    if not c:
        return "no complete cycle"
    liq = s["liquefied_cycle"]
    return (f"{s['cycles_done']} cycles: G = {c[0]['shear_modulus'] / 1e6:.4g} -> {c[-1]['shear_modulus'] / 1e6:.4g} MPa, "
            f"damping {100 * c[0]['damping_ratio']:.3g} -> {100 * c[-1]['damping_ratio']:.3g} %, "
            f"cyclic stress ratio {c[0]['stress_ratio_amplitude']:.3g} -> {c[-1]['stress_ratio_amplitude']:.3g}, "
            f"r_u {c[0]['ru_end']:.3g} -> {c[-1]['ru_end']:.3g}"
            + (f"; liquefied (p <= 5 % of p0) in cycle {liq:.2f}" if liq is not None else ""))


def undrained_line(s):
    """One line of an undrained summary's figures (GEM's or DEM's)."""
    liq = s["liquefied_axial_strain"]
    return (f"G = {s['shear_modulus'] / 1e6:.4g} MPa, peak q = {s['peak_q'] / 1e3:.4g} kPa at "
            f"{100 * s['peak_q_axial_strain']:.2f} %, p from {s['initial_p'] / 1e3:.4g} to {s['final_p'] / 1e3:.4g} kPa "
            f"(least {s['min_p'] / 1e3:.4g} kPa at {100 * s['min_p_axial_strain']:.2f} %)"
            + (f", liquefied (p <= 5 % of p0) at {100 * liq:.2f} %" if liq is not None else ""))

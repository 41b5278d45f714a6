"""``yade-fe2 cell``: element tests of one periodic cell by GEM (quasi-static).

Examples::

    yade-fe2 cell biaxial --cell cell.npz --axial-strain 0.10 --steps 100 --out gem --json
    yade-fe2 cell consolidate --cell cell.npz --pressure 3e5 --save-cell cell300.npz
    yade-fe2 cell shear --cell cell.npz --gamma 0.1 --steps 100 --normal-stress 2e5
    yade-fe2 cell undrained --cell cell.npz --axial-strain 0.05 --steps 50 --pressure 2e5
    yade-fe2 cell cyclic --cell cell.npz --amplitude 1e-3 --cycles 10 --steps-per-cycle 40 [--shear simple]
    yade-fe2 cell cyclic --cell cell.npz --stress-ratio 0.15 --cycles 30 [--strain-limit 0.05]
    yade-fe2 cell micro out/cells/point_00007_step_0009.npz out/cells/point_00007_step_0010.npz --out micro.png

Each writes ``<out>/gem_<test>.csv`` (the columns of :data:`yade_fe2.curves.COLUMNS`, as
``yade-fe2 dem biaxial``), ``.png``, ``.json`` and the checkpoint ``.ckpt`` (``--resume``
continues a stopped run); ``--save-cell`` and ``--yade-scene`` save the cell at the end of the
test, as a cell file and as a YADE scene. Progress goes to standard error; ``--json`` prints the summary
(initial Young's modulus and Poisson's ratio, peak stress ratio, friction angle at the peak,
wall time, iterations, ...) as the last line of standard output.
"""
import math
import os
import sys

from ..cli import add_json_flag
from ..errors import InputError
from .dem import cyclic_options


def _common(p, steps_default, steps=True):
    p.add_argument("--cell", required=True, help="cell file (.npz, from yade-fe2 pack)")
    if steps:
        p.add_argument("--steps", type=int, default=steps_default,
                       help="number of GEM steps" + (f" (default {steps_default})" if steps_default else
                                                     " (default: one per 25 %% change of pressure)"))
    p.add_argument("--tol", type=float, default=1e-8, help="equilibrium tolerance of GEM (default 1e-8)")
    p.add_argument("--max-cuts", type=int, default=None,
                   help="halvings of a failing step before giving up (default: the solver's, 8)")
    p.add_argument("--out", default=".", metavar="DIR", help="output folder (default: the current one)")
    p.add_argument("--resume", action="store_true", help="continue from the checkpoint in --out")
    p.add_argument("--quiet", action="store_true", help="no progress on standard error")
    p.add_argument("--save-cell", default=None, metavar="OUT.npz",
                   help="save the cell at the end of the test (e.g. to test it further)")
    p.add_argument("--yade-scene", default=None, metavar="PATH",
                   help="also write the cell at the end of the test as a YADE scene (.yade.gz) that O.load() can run")
    add_json_flag(p)


def add_parser(sub):
    p = sub.add_parser("cell", help="element tests of a cell by GEM (biaxial, undrained, cyclic, consolidate, shear)",
                       description="Element tests of a periodic cell solved to static equilibrium by GEM.")
    csub = p.add_subparsers(dest="cell_command", required=True, metavar="TEST")
    b = csub.add_parser("biaxial", help="drained biaxial test: σxx held, εyy driven compressive, σxy = 0",
                        description="Drained biaxial test by GEM: isotropic consolidation to σ3, then εyy "
                        "driven compressive with σxx = -σ3 and σxy = 0 held.")
    _common(b, 100)
    b.add_argument("--axial-strain", type=float, default=0.10, help="final axial strain -εyy (default 0.10)")
    b.add_argument("--lateral-stress", type=float, default=None, metavar="PA",
                   help="confining stress σ3 [Pa], compression positive (default: the cell's -σxx)")
    b.set_defaults(run=run_biaxial)
    u = csub.add_parser("undrained", help="undrained (constant-volume) biaxial test: εyy driven compressive, area held",
                        description="Undrained (constant-volume) biaxial test by GEM: isotropic consolidation to p0, "
                        "then εyy driven compressive with the cell's area held and γxy = 0 (the effective stress "
                        "path of an undrained test; a loose cell can liquefy).")
    _common(u, 100)
    u.add_argument("--axial-strain", type=float, default=0.10, help="final axial strain -εyy (default 0.10)")
    u.add_argument("--pressure", type=float, default=None, metavar="PA",
                   help="initial isotropic pressure p0 [Pa], compression positive (default: the cell's mean stress)")
    u.set_defaults(run=run_undrained)
    y = csub.add_parser("cyclic", help="cyclic undrained (constant-volume) test: εyy (or γxy) cycled, area held",
                        description="Strain-controlled cyclic undrained test by GEM: isotropic consolidation "
                        "to p0, then εyy cycled 0 -> -a -> +a -> 0 with the cell's area held and γxy = 0 (or, with "
                        "--shear simple, γxy cycled at constant area), every step in static equilibrium; shear "
                        "modulus, damping and pore pressure ratio cycle by cycle (gem_cyclic_cycles.csv), cyclic "
                        "liquefaction. With --stress-ratio the test is stress-controlled (gem_cyclic_stress.*): "
                        "the shear stress cycled at that ratio of p0 until liquefaction (p <= 5 %% of p0, a double "
                        "amplitude strain of --strain-limit, or flow).")
    _common(y, None, steps=False)
    cyclic_options(y, "--steps-per-cycle", "GEM steps per cycle", stress=True)
    y.add_argument("--snap-tol", type=float, default=5e-3,
                   help="with --stress-ratio: where τ jumps across its target between two equilibria, end the step "
                   "in the one past it if it misses by at most this times p0 (default 5e-3; 0: stop)")
    y.add_argument("--pressure", type=float, default=None, metavar="PA",
                   help="initial isotropic pressure p0 [Pa], compression positive (default: the cell's mean stress)")
    y.set_defaults(run=run_cyclic)
    c = csub.add_parser("consolidate", help="isotropic consolidation to a pressure (stress-controlled)",
                        description="Isotropic consolidation of a cell by GEM to σ = (-p, -p, 0).")
    _common(c, None)
    c.add_argument("--pressure", type=float, required=True, metavar="PA",
                   help="isotropic pressure p [Pa], compression positive")
    c.set_defaults(run=run_consolidate)
    s = csub.add_parser("shear", help="simple shear: γxy driven, εxx = 0, εyy = 0 or σyy held",
                        description="Simple shear by GEM: γxy driven with εxx = 0, and εyy = 0 (constant "
                        "volume) or σyy held at -normal_stress.")
    _common(s, 100)
    s.add_argument("--gamma", type=float, default=0.10, help="final engineering shear strain γxy (default 0.10)")
    s.add_argument("--normal-stress", type=float, default=None, metavar="PA",
                   help="σn [Pa] held on yy, compression positive (default: constant volume)")
    s.set_defaults(run=run_shear)
    m = csub.add_parser("micro", help="micro figures between two states of a cell (force chains, velocities)",
                        description="Force chains of the later state, grain velocities, angular velocities "
                        "and fluctuation velocities between two saved states of one cell (e.g. "
                        "cells/point_P_step_A.npz and _step_B.npz of an FE² run), per step.")
    m.add_argument("cells", nargs=2, metavar="CELL", help="the earlier and the later cell file (.npz)")
    m.add_argument("--steps", type=int, default=1, help="steps between the two states (default 1)")
    m.add_argument("--out", default="micro.png", help="PNG file to write (default micro.png)")
    add_json_flag(m)
    m.set_defaults(run=run_micro)


def _setup(args):
    from ..cell import Cell
    from ..gem import SolverOptions

    for name in ("lateral_stress", "pressure", "normal_stress"):
        v = getattr(args, name, None)
        if v is not None and not (math.isfinite(v) and v > 0):
            raise InputError(f"--{name.replace('_', '-')} must be a positive stress [Pa] (compression positive), got {v!r}")
    if getattr(args, "steps", None) is not None and args.steps < 1:
        raise InputError(f"--steps must be a positive integer, got {args.steps}")
    if not (0 < args.tol < 1):
        raise InputError(f"--tol must be in (0, 1), got {args.tol!r}")
    if args.max_cuts is not None and args.max_cuts < 0:
        raise InputError(f"--max-cuts must be >= 0, got {args.max_cuts}")
    _check_saves(args)
    cell = Cell.load(args.cell)
    kw = {"tol": args.tol}
    if args.max_cuts is not None:
        kw["max_cuts"] = args.max_cuts
    return cell, SolverOptions(**kw)


def _progress(args, label):
    if args.quiet:
        return None

    def show(row):
        print(f"[{label}] step {row['step']}/{row['total_steps']}  exx {row['exx']:+.3e} eyy {row['eyy']:+.3e} "
              f"gxy {row['gxy']:+.3e}  σ1/σ3 {row['stress_ratio']:.4f}  p {row['p']:.5g} Pa  "
              f"it {int(row['iterations'])} damped {row['damped_iterations']} relax {row['relaxation_steps']} "
              f"(dissipative {row['dissipative_steps']}) "
              f"sub {row['substeps']}  "
              f"{row['step_time']:.3f} s", file=sys.stderr, flush=True)

    return show


def _solver_work(s):
    """The solver's work in an element test's summary, as printed after its wall time."""
    return (f"{s['wall_time']:.1f} s, {s['iterations']} iterations ({s['damped_iterations']} pseudo-transient), "
            f"{s['relaxation_steps']} relaxation steps ({s['collapse_steps']} steps settled a collapse "
            f"by {s['dissipative_steps']} dissipative ones)")


#: The summary keys that say what a test did, kept in a saved cell's provenance.
_TEST_PARAMETERS = ("pressure", "lateral_stress", "normal_stress", "axial_strain", "gamma", "amplitude",
                    "stress_ratio", "strain_limit", "cycles_asked", "shear")


def _check_saves(args):
    """The folders of ``--save-cell`` and ``--yade-scene``, checked before the test runs."""
    for path in (args.save_cell, args.yade_scene):
        if path:
            folder = os.path.dirname(os.path.abspath(path))
            if not os.path.isdir(folder):
                raise InputError(f"cannot write {path!r}: folder {folder!r} does not exist")


def _report(args, res, test):
    """The summary printed with ``--json``: the test's figures and files, and the cell at the end
    of the test saved where ``--save-cell`` and ``--yade-scene`` say (its provenance names the
    test and its parameters)."""
    s = res["summary"]
    out = dict({k: v for k, v in s.items() if k != "initial_tangent"},
               **{k: os.path.abspath(v) for k, v in res["files"].items()})
    if args.save_cell or args.yade_scene:
        c = res["gem"].cell()
        given = {k: s[k] for k in _TEST_PARAMETERS if s.get(k) is not None}
        c.provenance = dict(c.provenance, **{test: dict(given, by=f"yade_fe2.elementtests.{test}", tol=args.tol,
                                                        steps_done=s["steps_done"])})
        if args.save_cell:
            path = args.save_cell if args.save_cell.endswith(".npz") else args.save_cell + ".npz"
            c.save(path)
            out["saved_cell"] = os.path.abspath(path)
        if args.yade_scene:
            from ..yadeio import export_scene

            export_scene(c, args.yade_scene)
            out["yade_scene"] = os.path.abspath(args.yade_scene)
    return out


def run_biaxial(args):
    from .. import elementtests

    if not (math.isfinite(args.axial_strain) and args.axial_strain > 0):
        raise InputError(f"--axial-strain must be > 0 (compressive), got {args.axial_strain!r}")
    cell, options = _setup(args)
    res = elementtests.biaxial(cell, args.axial_strain, args.steps, args.lateral_stress, options, args.out,
                               _progress(args, "gem biaxial"), args.resume)
    s = res["summary"]
    if not args.json:
        print(f"GEM biaxial of {s['n_grains']} grains to {args.axial_strain:g} axial strain in {s['steps']} steps: "
              + _solver_work(s))
        print(f"  E = {s['young'] / 1e6:.4g} MPa, ν = {s['poisson']:.3f} (initial tangent: {s['young_tangent'] / 1e6:.4g} MPa, "
              f"{s['poisson_tangent']:.3f}), peak σ1/σ3 = {s['peak_stress_ratio']:.3f} (φ = {s['peak_friction_deg']:.1f}°) "
              f"at {100 * s['peak_axial_strain']:.2f} %  -> {res['files']['csv']}")
        if s["ellipticity_lost_step"] is None:
            print(f"  the tangent stays elliptic (smallest indicator {s['min_ellipticity']:.3f}): no shear band")
        else:
            print(f"  the tangent first admits a shear band at {100 * s['ellipticity_lost_axial_strain']:.2f} % "
                  f"(step {s['ellipticity_lost_step']}), band at {s['band_angle_at_loss']:.1f}° to the σ3 direction")
    return _report(args, res, "biaxial")


def run_undrained(args):
    from .. import elementtests
    from .dem import undrained_line

    if not (math.isfinite(args.axial_strain) and args.axial_strain > 0):
        raise InputError(f"--axial-strain must be > 0 (compressive), got {args.axial_strain!r}")
    cell, options = _setup(args)
    res = elementtests.undrained(cell, args.axial_strain, args.steps, args.pressure, options, args.out,
                                 _progress(args, "gem undrained"), args.resume)
    s = res["summary"]
    if not args.json:
        print(f"GEM undrained biaxial of {s['n_grains']} grains to {args.axial_strain:g} axial strain in {s['steps']} "
              "steps: " + _solver_work(s))
        print(f"  {undrained_line(s)} (initial tangent: G = {s['shear_modulus_tangent'] / 1e6:.4g} MPa)  "
              f"-> {res['files']['csv']}")
    return _report(args, res, "undrained")


def run_cyclic(args):
    from .. import elementtests
    from .dem import cyclic_line, stress_controlled

    if stress_controlled(args):
        return _run_cyclic_stress(args)
    amplitude = 1e-3 if args.amplitude is None else args.amplitude
    cell, options = _setup(args)
    res = elementtests.cyclic(cell, amplitude, args.cycles, args.steps_per_cycle, args.pressure, options,
                              args.out, _progress(args, "gem cyclic"), args.resume,
                              stop_at_liquefaction=not args.no_stop, shear=args.shear)
    s = res["summary"]
    if not args.json:
        print(f"GEM cyclic undrained ({args.shear} shear) of {s['n_grains']} grains, ±{amplitude:g}, "
              f"{args.steps_per_cycle} steps per cycle: " + _solver_work(s))
        print(f"  {cyclic_line(s)} (initial tangent: G = {s['shear_modulus_tangent'] / 1e6:.4g} MPa)  "
              f"-> {res['files']['csv']}, {res['files']['cycles_csv']}")
    return _report(args, res, "cyclic")


def _run_cyclic_stress(args):
    from .. import elementtests
    from .dem import cyclic_line

    cell, options = _setup(args)
    res = elementtests.cyclic_stress(cell, args.stress_ratio, args.cycles, args.steps_per_cycle, args.pressure,
                                     options, args.out, _progress(args, "gem cyclic (stress)"), args.resume,
                                     strain_limit=args.strain_limit, stop_at_liquefaction=not args.no_stop,
                                     shear=args.shear, snap_tol=args.snap_tol)
    s = res["summary"]
    if not args.json:
        crit, snaps = s["liquefaction_criterion"], s["snaps"]
        print(f"GEM stress-controlled cyclic undrained ({args.shear} shear) of {s['n_grains']} grains, "
              f"τa/p0 = {args.stress_ratio:g}, {args.steps_per_cycle} steps per cycle ({s['trials_per_step']:.2f} "
              "trials a step): " + _solver_work(s))
        print(f"  {cyclic_line(s)}; " + (f"liquefaction ({crit}) at N_L = {s['liquefaction_cycle']:.3f} cycles"
                                         if crit else f"no liquefaction in {s['steps_done'] / args.steps_per_cycle:g} cycles")
              + (f"; {len(snaps)} snaps (τ off its target by up to {s['max_snap_error']:.2g} p0)" if snaps else "")
              + f"  -> {res['files']['csv']}, {res['files']['cycles_csv']}")
    return _report(args, res, "cyclic_stress")


def run_consolidate(args):
    from .. import elementtests

    cell, options = _setup(args)
    res = elementtests.consolidate(cell, args.pressure, args.steps, options, args.out,
                                   _progress(args, "gem consolidate"), args.resume)
    s = res["summary"]
    out = _report(args, res, "consolidate")
    if not args.json:
        print(f"GEM consolidation of {s['n_grains']} grains to p = {args.pressure:.6g} Pa in {s['steps']} steps: "
              f"p = {s['final_p']:.8g} Pa, εv = {100 * s['final_ev']:.4f} %, e = {s['final_void_ratio']:.4f}, "
              f"{s['wall_time']:.1f} s" + (f"  -> {out['saved_cell']}" if args.save_cell else ""))
    return out


def run_shear(args):
    from .. import elementtests

    if not (math.isfinite(args.gamma) and args.gamma > 0):
        raise InputError(f"--gamma must be > 0, got {args.gamma!r}")
    cell, options = _setup(args)
    res = elementtests.shear(cell, args.gamma, args.steps, args.normal_stress, options, args.out,
                             _progress(args, "gem shear"), args.resume)
    s = res["summary"]
    if not args.json:
        print(f"GEM simple shear of {s['n_grains']} grains to γ = {args.gamma:g} in {s['steps']} steps: "
              + _solver_work(s))
        print(f"  G = {s['shear_modulus'] / 1e6:.4g} MPa, peak |τ|/σn = {s['peak_shear_ratio']:.3f} "
              f"({s['peak_shear_friction_deg']:.1f}°), peak σ1/σ3 = {s['peak_stress_ratio']:.3f}  -> {res['files']['csv']}")
    return _report(args, res, "shear")


def run_micro(args):
    from ..cell import Cell
    from ..microplots import plot_micro

    a, b = (Cell.load(p) for p in args.cells)
    figs = plot_micro(a, b, args.out, steps=args.steps,
                      title=f"{os.path.basename(args.cells[0])} -> {os.path.basename(args.cells[1])}")
    if not args.json:
        print(f"micro figures -> {args.out}: mean |v| {figs['mean_velocity']:.3g} m/step, mean fluctuation "
              f"{figs['mean_fluctuation']:.3g} m/step, force chains along {figs['force_chain_direction_deg']:.1f}°")
    return dict(figs, png=os.path.abspath(args.out))

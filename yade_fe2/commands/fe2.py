"""``yade-fe2 fe2 biaxial``: the FE² biaxial test of the paper (§5), and ``yade-fe2 fe2 footing``:
a rigid strip footing pushed into a layer under a surcharge; GEM cells or a test law.

Examples::

    yade-fe2 fe2 biaxial --sigma3 2e5 --axial-strain 0.05 --steps 50 --mesh 4x8 --law gem --workers 2 --out out/b02
    yade-fe2 fe2 biaxial --law toy --steps 20 --out out/toy --json
    mpirun -n 4 yade-fe2 fe2 biaxial --mpi --law gem --out out/mpi
    yade-fe2 fe2 biaxial ... --out out/b02 --resume        # continue after a crash
    yade-fe2 fe2 footing --surcharge 2e5 --settlement 0.05 --mesh 6x4 --grains 50 --workers 2 --out out/f
"""
import logging
import os
import sys

from ..cli import add_json_flag


def add_parser(sub):
    p = sub.add_parser("fe2", help="FE² macro analyses (scikit-fem model, a cell at every Gauss point)",
                       description="FE² macro analyses: scikit-fem plane-strain model with a point law "
                                   "(GEM cell) at every Gauss point. SI units, compression negative.")
    cases = p.add_subparsers(dest="case", required=True, metavar="CASE")
    b = cases.add_parser("biaxial", help="drained biaxial test of a 5 cm x 10 cm specimen (paper §5)",
                         description="FE² drained biaxial test: bottom fixed vertically, top displaced "
                                     "down, confining pressure on the sides, rough platens unless --smooth.")
    g = b.add_argument_group("test")
    g.add_argument("--sigma3", type=float, default=2e5, help="confining pressure σ3 [Pa] (default 2e5)")
    g.add_argument("--axial-strain", type=float, default=0.05, help="final axial strain, compression magnitude (default 0.05)")
    g.add_argument("--steps", type=int, default=50, help="number of load steps (default 50)")
    g.add_argument("--width", type=float, default=0.05, help="specimen width [m] (default 0.05)")
    g.add_argument("--height", type=float, default=0.10, help="specimen height [m] (default 0.10)")
    g.add_argument("--smooth", action="store_true", help="smooth platens (default: rough, laterally fixed)")
    _add_common(b, mesh="4x8")
    f = cases.add_parser("footing", help="rigid strip footing pushed into a layer under a surcharge",
                         description="FE² strip footing (half of it, by symmetry): a rigid footing of half-width "
                                     "B on a weightless layer, pushed down by settlement x B, the surcharge on "
                                     "the rest of the surface, the cells starting at its isotropic pressure; "
                                     "symmetry plane and far side on rollers, base fixed, rough footing unless "
                                     "--smooth. Curve: footing pressure q (compression positive) against s/B.")
    g = f.add_argument_group("problem")
    g.add_argument("--surcharge", type=float, default=2e5,
                   help="surcharge p0 on the surface beside the footing, and the cells' initial pressure [Pa] "
                        "(default 2e5)")
    g.add_argument("--settlement", type=float, default=0.05,
                   help="final settlement over the footing's half-width, s/B (default 0.05)")
    g.add_argument("--steps", type=int, default=20, help="number of load steps (default 20)")
    g.add_argument("--half-width", type=float, default=0.01, help="the footing's half-width B [m] (default 0.01)")
    g.add_argument("--width", type=float, default=0.06, help="the layer's half-width [m] (default 0.06)")
    g.add_argument("--depth", type=float, default=0.04, help="the layer's depth [m] (default 0.04)")
    g.add_argument("--smooth", action="store_true", help="smooth footing (default: rough, laterally fixed)")
    _add_common(f, mesh="6x4", save_cells="edge", cells_help="edge (nearest the footing's edge), centre, none or i,j,k")


def _add_common(b, mesh, save_cells="centre", cells_help="centre, none or i,j,k"):
    g = b.add_argument_group("discretisation and material")
    g.add_argument("--mesh", default=mesh, help=f"elements across x height, NXxNY (default {mesh})")
    g.add_argument("--element", default="q4", help="q4 (bilinear), q8 (serendipity) or q9 (biquadratic); default q4")
    g.add_argument("--law", default="gem", help="gem (GEM cells), elastic or toy (nonlinear elastic test law); default gem")
    g.add_argument("--grains", type=int, default=200, help="grains per GEM cell (default 200)")
    g.add_argument("--friction", type=float, default=25.0, help="contact friction angle of GEM cells [deg] (default 25)")
    g.add_argument("--seed", type=int, default=0, help="random seed of the cells (default 0)")
    g.add_argument("--heterogeneous", action="store_true", help="a different random cell at every Gauss point")
    g.add_argument("--cell-option", action="append", default=[], metavar="KEY=VALUE",
                   help="a setting of the GEM cells' solver (yade_fe2.gem.SolverOptions), e.g. restart_first=false; "
                        "repeatable")
    g = b.add_argument_group("solver")
    g.add_argument("--tol", type=float, default=1e-6, help="relative force residual tolerance (default 1e-6)")
    g.add_argument("--max-iter", type=int, default=20, help="Newton iterations per step before a cutback (default 20)")
    g.add_argument("--max-cutbacks", type=int, default=6, help="halvings of a failing step (default 6)")
    g.add_argument("--grow-after", type=int, default=None,
                   help="double a cut-back sub-step again after this many converged sub-steps in a row (off by "
                        "default, or 0: sub-steps keep the size they were cut to until the step's end; 2 is a usual choice)")
    g.add_argument("--accept-tol", type=float, default=None,
                   help="accept a stalled Newton iterate whose residual is at most this (off by default; "
                        "such steps keep their residual in curve.csv and count as loose_steps)")
    g.add_argument("--follow-tol", type=float, default=None,
                   help="where Newton stalls at a residual of at most this, the cells follow the iterates "
                        "(committed after each) until Newton converges (default: the solver's, "
                        "yade_fe2.fe2.solver.FOLLOW_TOL; 0 turns it off)")
    g.add_argument("--last-follow-tol", type=float, default=None,
                   help="the same limit at the smallest sub-step, where a stall would stop the run (default: "
                        "the solver's, yade_fe2.fe2.solver.LAST_FOLLOW_TOL; 0: --follow-tol there too)")
    g.add_argument("--line-search", type=int, default=0,
                   help="halvings of a Newton correction that makes a cell fail or multiplies the unbalanced "
                        "force more than tenfold (default 0: none; 4 is a usual choice)")
    g.add_argument("--max-strain-change", type=float, default=None,
                   help="largest change of a Gauss point's strain by one Newton correction at the smallest sub-step; "
                        "larger ones are scaled down (default: the solver's, yade_fe2.fe2.solver.MAX_STRAIN_CHANGE; 0: no limit)")
    g.add_argument("--last-follow-iter", type=int, default=None,
                   help="iterations allowed while the cells follow at the smallest sub-step (default 3 x --max-iter)")
    g.add_argument("--collapse-jump", type=float, default=None,
                   help="at the smallest sub-step the cells also follow a stalled iterate where a cell has "
                        "collapsed: its stress jumped by more than this fraction of its pressure beyond its "
                        "tangent's prediction (default: the solver's, yade_fe2.fe2.solver.COLLAPSE_JUMP; 0: never)")
    g.add_argument("--workers", type=int, default=1, help="worker processes owning the points (default 1: serial)")
    g.add_argument("--mpi", action="store_true", help="distribute the points over MPI ranks (run under mpirun)")
    g = b.add_argument_group("output")
    g.add_argument("--out", required=True, help="output folder")
    g.add_argument("--resume", action="store_true", help="continue from OUT/checkpoint.pkl (fresh start if none); "
                   "only --max-iter, --max-cutbacks and --last-follow-iter may differ from the stopped run's")
    g.add_argument("--overwrite", action="store_true", help="start afresh even if OUT holds a run")
    g.add_argument("--save-cells", default=save_cells, help=f"Gauss points whose cell is saved every step: {cells_help}")
    g.add_argument("--plot-every", type=int, default=None, help="redraw the PNGs every N steps (default steps/10)")
    g.add_argument("--no-vtk", action="store_true", help="do not write the VTK series")
    g.add_argument("--no-hdf5", action="store_true", help="do not write results.h5")
    g.add_argument("--no-plots", action="store_true", help="do not draw PNGs")
    g.add_argument("--quiet", action="store_true", help="no progress bar")
    add_json_flag(b)
    b.set_defaults(run=run)


def _progress_bar(steps, enabled):
    if not enabled:
        return None, lambda: None
    try:
        from tqdm import tqdm
    except ImportError:  # plain lines instead of a bar
        def report(step, total, rec):
            print(f"step {step}/{total}  iterations {rec['iterations']}  wall {rec['wall_time']:.1f} s",
                  file=sys.stderr, flush=True)
        return report, lambda: None
    bar = tqdm(total=steps, unit="step", file=sys.stderr, dynamic_ncols=True, disable=None)

    def report(step, total, rec):
        bar.n = step
        bar.set_postfix(it=rec["iterations"], cut=rec["cutbacks"], refresh=False)
        bar.refresh()
    return report, bar.close


def _case_kwargs(args):
    """The case's own arguments: ``(run function, keywords)``."""
    if args.case == "footing":
        from ..fe2.footing import run_footing

        return run_footing, dict(surcharge=args.surcharge, settlement=args.settlement, half_width=args.half_width,
                                 width=args.width, depth=args.depth)
    from ..fe2.biaxial import run_biaxial

    return run_biaxial, dict(sigma3=args.sigma3, axial_strain=args.axial_strain, width=args.width,
                             height=args.height)


def run(args):
    solve, case_kw = _case_kwargs(args)
    cell_options = None
    if args.cell_option:
        from ..gem import SolverOptions

        cell_options = SolverOptions.parse(args.cell_option)

    mode = "mpi" if args.mpi else ("processes" if args.workers > 1 else "serial")
    root = True
    if args.mpi:
        from mpi4py import MPI

        root = MPI.COMM_WORLD.Get_rank() == 0
    logger = logging.getLogger("yade_fe2.fe2")
    handler = None
    if root:
        os.makedirs(args.out, exist_ok=True)
        handler = logging.FileHandler(os.path.join(args.out, "newton.log"))
        handler.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(message)s"))
        logger.addHandler(handler)
        console = logging.StreamHandler(sys.stderr)  # cutbacks and warnings also on the console
        console.setLevel(logging.WARNING)
        console.setFormatter(logging.Formatter("yade-fe2: %(levelname)s: %(message)s"))
        logger.addHandler(console)
        level = logger.level
        logger.setLevel(logging.INFO)
    progress, close = _progress_bar(args.steps, root and not args.quiet)
    try:
        summary = solve(
            args.out, **case_kw, steps=args.steps, mesh=args.mesh, element=args.element,
            smooth=args.smooth, law=args.law, grains=args.grains, seed=args.seed, friction_deg=args.friction,
            heterogeneous=args.heterogeneous, cell_options=cell_options, mode=mode, workers=args.workers, resume=args.resume,
            overwrite=args.overwrite, save_cells=args.save_cells, vtk=not args.no_vtk,
            hdf5=not args.no_hdf5, plots=not args.no_plots, plot_every=args.plot_every, tol=args.tol,
            max_iter=args.max_iter, max_cutbacks=args.max_cutbacks, progress=progress,
            accept_tol=args.accept_tol, grow_after=args.grow_after or None,
            **({} if args.follow_tol is None else {"follow_tol": args.follow_tol or None}),
            **({} if args.last_follow_tol is None else {"last_follow_tol": args.last_follow_tol or None}),
            line_search=args.line_search,
            **({} if args.collapse_jump is None else {"collapse_jump": args.collapse_jump or None}),
            last_follow_iter=args.last_follow_iter,
            **({} if args.max_strain_change is None else {"max_strain_change": args.max_strain_change or None}),
        )
    finally:
        close()
        if handler is not None:
            logger.setLevel(level)
            logger.removeHandler(console)
            logger.removeHandler(handler)
            handler.close()
    if summary is None:  # MPI rank other than 0: rank 0 reports
        args.json = False
        return {}
    if not args.json:
        if args.case == "footing":
            print(f"peak footing pressure {summary['peak_footing_pressure'] / 1e6:.4g} MPa "
                  f"({summary['peak_pressure_ratio']:.4g} x the surcharge) at s/B = "
                  f"{100 * summary['settlement_ratio_at_peak']:.3g} %, {summary['newton_iterations']} Newton "
                  f"iterations, {summary['wall_time']:.1f} s; outputs in {args.out}")
            where, lost, slack = "s/B", "ellipticity_lost_settlement_ratio", "no_stiffness_first_settlement_ratio"
        else:
            print(f"peak deviator {summary['peak_deviator'] / 1e6:.4g} MPa at axial strain "
                  f"{100 * summary['axial_strain_at_peak']:.3g} %, {summary['newton_iterations']} Newton "
                  f"iterations, {summary['wall_time']:.1f} s; outputs in {args.out}")
            where, lost, slack = "axial strain", "ellipticity_lost_axial_strain", "no_stiffness_first_axial_strain"
        if summary["ellipticity_lost_step"] is None:
            print("no Gauss point's tangent lost ellipticity (no shear band is admitted)")
        else:
            print(f"first loss of ellipticity at step {summary['ellipticity_lost_step']} ({where} "
                  f"{100 * summary[lost]:.3g} %), band at "
                  f"{summary['band_angle_at_loss']:.1f}° to the horizontal; at most "
                  f"{100 * summary['max_lost_fraction']:.0f} % of the model lost it")
        if summary["no_stiffness_steps"]:
            print(f"Gauss points without stiffness (cells come apart) in {summary['no_stiffness_steps']} steps, "
                  f"at most {summary['max_no_stiffness_points']} at a time, first at {where} "
                  f"{100 * summary[slack]:.3g} %")
        if summary["collapse_steps"]:
            print(f"cells collapsed at Gauss point(s) {', '.join(map(str, summary['collapsed_points']))}: "
                  f"followed in {summary['collapse_steps']} sub-steps at the smallest step size")
        if summary["capped_corrections"]:
            print(f"{summary['capped_corrections']} Newton corrections scaled down to --max-strain-change")
        if summary["regrown_substeps"]:
            print(f"cut-back sub-steps doubled again {summary['regrown_substeps']} times (--grow-after)")
    return summary

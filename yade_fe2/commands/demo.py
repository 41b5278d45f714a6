"""``yade-fe2 demo``: the README's main job, a small FE² biaxial test with GEM cells.

It is ``yade-fe2 fe2 biaxial`` with a built-in case small enough for a few minutes on two cores
(printed when it starts): a 5 cm x 10 cm specimen, rough platens, σ3 = 0.2 MPa, a coarse Q4 mesh
whose every Gauss point holds its own copy of one periodic GEM cell packed by YADE and
consolidated to σ3. Outputs (curve CSV/PNG, VTK series for ParaView, HDF5, deformed mesh and
max-shear-strain PNGs, the loss-of-ellipticity map and log, the centre cell at every step) go to
``--out``; ``--resume`` continues an interrupted demo.
"""
import os

from ..cli import add_json_flag

#: The demo case, as ``yade-fe2 fe2 biaxial`` arguments.
CASE = ("--law", "gem", "--mesh", "2x4", "--element", "q4", "--grains", "100", "--seed", "1",
        "--sigma3", "2e5", "--axial-strain", "0.03", "--steps", "15")


def add_parser(sub):
    p = sub.add_parser("demo", help="small FE² biaxial test with GEM cells (the README's main job)",
                       description="Runs `yade-fe2 fe2 biaxial` on a built-in small case: "
                                   + " ".join(CASE) + ".")
    p.add_argument("--out", default="out/demo", help="output folder (default out/demo)")
    p.add_argument("--workers", type=int, default=None,
                   help="worker processes (default: 2, or 1 on a one-core machine)")
    p.add_argument("--resume", action="store_true", help="continue an interrupted demo in --out")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    add_json_flag(p)
    p.set_defaults(run=run)


def fe2_argv(args):
    """The ``yade-fe2`` arguments of the equivalent ``fe2 biaxial`` run."""
    workers = args.workers if args.workers is not None else min(2, os.cpu_count() or 1)
    argv = ["fe2", "biaxial", *CASE, "--workers", str(workers), "--out", args.out]
    if args.resume:
        argv.append("--resume")
    else:
        argv.append("--overwrite")
    if args.quiet:
        argv.append("--quiet")
    if args.json:
        argv.append("--json")
    return argv


def run(args):
    from ..cli import build_parser

    argv = fe2_argv(args)
    print("yade-fe2 demo: yade-fe2 " + " ".join(argv), flush=True)
    fe2_args = build_parser().parse_args(argv)
    summary = fe2_args.run(fe2_args)
    if not args.json:
        print(f"yade-fe2 demo: curve {os.path.join(args.out, 'curve.csv')} and curve.png, ParaView "
              f"series mesh.pvd and points.pvd, results.h5, mesh.png, gamma_max.png, ellipticity.png, "
              f"localization.csv, cells/ in {args.out}")
    return summary

"""``yade-fe2 pack``: pack a random periodic cell isotropically with YADE and report its structure.

Example: ``yade-fe2 pack --n 200 --seed 1 --out cell.npz --json``.
"""
import os
import time

from ..cli import add_json_flag
from ..errors import InputError


def add_parser(sub):
    p = sub.add_parser(
        "pack",
        help="pack a periodic cell of random disks to an isotropic stress with YADE",
        description="Pack N random disks (diameters uniform in [dmin, dmax]) in a periodic cell with "
        "YADE, compact it frictionless to the isotropic 2D stress p0, give the contacts the "
        "material's friction, save the cell (.npz) and print its structure indices.",
    )
    p.add_argument("--n", type=int, default=200, help="number of grains (>= 10; default 200)")
    p.add_argument("--seed", type=int, default=1, help="random seed (default 1)")
    p.add_argument("--dmin", type=float, default=0.3e-3, help="smallest diameter [m] (default 0.3e-3)")
    p.add_argument("--dmax", type=float, default=0.6e-3, help="largest diameter [m] (default 0.6e-3)")
    p.add_argument("--p0", type=float, default=0.2e6, help="isotropic confining stress [Pa], compression positive (default 0.2e6)")
    p.add_argument("--kn", type=float, default=5.0e4, help="normal contact stiffness [N/m] (default 5e4)")
    p.add_argument("--kt", type=float, default=3.5e4, help="tangential contact stiffness [N/m] (default 3.5e4)")
    p.add_argument("--friction", type=float, default=25.0, help="contact friction angle after packing [deg] (default 25)")
    p.add_argument("--cohesion", type=float, default=0.0, help="contact cohesion [N] of the packed contacts (default 0)")
    p.add_argument("--thickness", type=float, default=1.0e-3, help="disk thickness t [m] (default 1e-3)")
    p.add_argument("--packing-friction", type=float, default=0.0, help="friction angle during compaction [deg] (default 0)")
    p.add_argument("--out", default="cell.npz", help="output cell file (default cell.npz)")
    p.add_argument("--yade-scene", default=None, metavar="PATH",
                   help="also write the cell as a YADE scene (.yade.gz) that O.load() can run")
    add_json_flag(p)
    p.set_defaults(run=run)


def run(args):
    from .. import packing, structure, yadeio
    from ..cell import Material

    out = args.out if args.out.endswith(".npz") else args.out + ".npz"
    folder = os.path.dirname(os.path.abspath(out))
    if not os.path.isdir(folder):
        raise InputError(f"cannot write {out!r}: folder {folder!r} does not exist")
    material = Material(kn=args.kn, kt=args.kt, friction_deg=args.friction, cohesion=args.cohesion,
                        thickness=args.thickness)
    t0 = time.perf_counter()
    cell = packing.pack_cell(args.n, args.dmin, args.dmax, seed=args.seed, material=material, p0=args.p0,
                             packing_friction_deg=args.packing_friction)
    wall = time.perf_counter() - t0
    cell.save(out)
    summary = {"cell": os.path.abspath(out)}
    if args.yade_scene:
        yadeio.export_scene(cell, args.yade_scene)
        summary["yade_scene"] = os.path.abspath(args.yade_scene)
    summary.update(structure.indices(cell))
    prov = cell.provenance
    summary.update({"seed": args.seed, "dem_steps": prov["dem_steps"], "dt": prov["dt"],
                    "unbalanced_force": prov["unbalanced_force"], "wall_time": wall,
                    "yade_version": prov["yade_version"]})
    if not args.json:
        print(f"packed {cell.n_grains} grains in {wall:.1f} s ({prov['dem_steps']} DEM steps) -> {out}")
        print(f"  void ratio {summary['void_ratio']:.4f}, coordination {summary['coordination']:.3f} "
              f"({summary['coordination_no_rattlers']:.3f} without {summary['n_rattlers']} rattlers), "
              f"fabric ratio {summary['fabric_ratio']:.3f}, p {summary['p']:.6g} Pa")
    return summary

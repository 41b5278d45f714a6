"""``yade-fe2 dem biaxial``: drained biaxial test of a cell with YADE's dynamic DEM (reference curve).

Example: ``yade-fe2 dem biaxial --cell cell.npz --axial-strain 0.10 --records 100 --out dem --json``
writes ``dem/dem_biaxial.csv`` (the columns of :data:`yade_fe2.curves.COLUMNS`),
``dem/dem_biaxial.png`` (stress ratio and volumetric strain against axial strain) and
``dem/dem_biaxial.json`` (the summary also printed with ``--json``).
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
    b.add_argument("--cell", required=True, help="cell file (.npz, from yade-fe2 pack)")
    b.add_argument("--axial-strain", type=float, default=0.10, help="final axial strain -εyy (default 0.10)")
    b.add_argument("--records", type=int, default=100, help="rows of the curve, dense at small strain (default 100)")
    b.add_argument("--lateral-stress", type=float, default=None, metavar="PA",
                   help="confining stress σ3 [Pa], compression positive (default: the cell's -σxx)")
    b.add_argument("--strain-rate", type=float, default=None, metavar="R",
                   help="axial strain rate [1/s] (default: from --inertial-number)")
    b.add_argument("--inertial-number", type=float, default=1e-4,
                   help="inertial number I = rate·d·sqrt(ρ/σ3) of the default rate (default 1e-4)")
    b.add_argument("--damping", type=float, default=0.2, help="Cundall's local damping (default 0.2)")
    b.add_argument("--out", default=".", metavar="DIR", help="output folder (default: the current one)")
    add_json_flag(b)
    b.set_defaults(run=run_biaxial)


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


def run_biaxial(args):
    from .. import dem
    from ..cell import Cell

    cell = Cell.load(args.cell)
    if not os.path.isdir(args.out):
        try:
            os.makedirs(args.out)
        except OSError as exc:
            raise InputError(f"cannot create the output folder {args.out!r}: {exc}") from exc
    csv = os.path.join(args.out, "dem_biaxial.csv")
    res = dem.biaxial(cell, axial_strain=args.axial_strain, lateral_stress=args.lateral_stress,
                      strain_rate=args.strain_rate, inertial_number=args.inertial_number,
                      damping=args.damping, n_records=args.records, out=csv)
    s = res["summary"]
    png = os.path.join(args.out, "dem_biaxial.png")
    plot_biaxial(res["curve"], png, title=f"DEM biaxial, {cell.n_grains} grains, σ3 = {s['lateral_stress'] / 1e6:.3g} MPa")
    summary = dict(s, cell=os.path.abspath(args.cell), csv=os.path.abspath(csv), png=os.path.abspath(png))
    with open(os.path.join(args.out, "dem_biaxial.json"), "w") as f:
        json.dump(summary, f, indent=1)
    if not args.json:
        print(f"DEM biaxial of {cell.n_grains} grains to {args.axial_strain:g} axial strain: "
              f"{s['dem_steps']} steps in {s['wall_time']:.1f} s (I = {s['inertial_number']:.2g})")
        print(f"  E = {s['young'] / 1e6:.4g} MPa, ν = {s['poisson']:.3f}, peak σ1/σ3 = {s['peak_stress_ratio']:.3f} "
              f"(φ = {s['peak_friction_deg']:.1f}°) at {100 * s['peak_axial_strain']:.2f} %  -> {csv}, {png}")
    return summary

"""Mesh study of the FE² biaxial test (issue 5, study 7): the same test on three meshes.

Rough platens, σ3 = 0.2 MPa, one GEM cell (seed 1, packed at σ3) copied to every Gauss point; Q4
meshes 1×2, 2×4 and 4×8 by default. Before the peak the curves should agree (the response is
homogeneous enough); after it, localisation of the softening cells makes the curve depend on
the mesh, as the paper's own limits (no regularisation) predict. A run that stops
(``ConvergenceError``) keeps its converged steps and is reported. Resumable; writes
``validation/results/mesh_study[_quick]/`` (``table.md``, ``table.json``, ``curves.png`` and each
mesh's ``gamma_max``). Every run's band contrast (:func:`specimen_dem_study.band_angles` on its
final γ_max field: 1 + the best straight strip's excess over its rows / the field mean; near 1
no band, 3.71 for the DEM specimen) is tabulated, and where the cells' tangents first admit a
band (loss of ellipticity, the run's ``localization.csv``). ``--heterogeneous`` puts a different random
cell at every Gauss point instead (results in ``mesh_study_heterogeneous``): does the scatter of
the cells alone localise the specimen?

    /usr/bin/python3 validation/mesh_study.py [--quick] [--heterogeneous]
"""
import argparse
import os
import shutil
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import _common as C  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="30-grain cells, meshes 1x1 and 1x2, 1 %% in 4 steps")
    ap.add_argument("--meshes", default=None, help="comma-separated NXxNY (default 1x2,2x4,4x8)")
    ap.add_argument("--grains", type=int, default=None, help="grains per cell (default 50)")
    ap.add_argument("--axial-strain", type=float, default=None, help="default 0.04")
    ap.add_argument("--steps", type=int, default=None, help="default 16")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--heterogeneous", action="store_true", help="a different random cell at every Gauss point")
    args = ap.parse_args(argv)
    q = args.quick
    meshes = (args.meshes or ("1x1,1x2" if q else "1x2,2x4,4x8")).split(",")
    grains = args.grains or (30 if q else 50)
    strain = args.axial_strain or (0.01 if q else 0.04)
    steps = args.steps or (4 if q else 16)
    name = ("mesh_study_quick" if q else "mesh_study") + ("_heterogeneous" if args.heterogeneous else "")
    work = os.path.join(C.WORK, f"{name}_{grains}_{strain:g}_{steps}")
    results = os.path.join(C.RESULTS, name)
    os.makedirs(results, exist_ok=True)

    import numpy as np

    from specimen_dem_study import band_contrast, gauss_band

    from yade_fe2.fe2.biaxial import GemFactory

    def final_band_contrast(out):
        import h5py

        with h5py.File(os.path.join(out, "results.h5"), "r") as f:
            g = f["steps"][sorted(f["steps"].keys())[-1]]["gamma_max"][:]
            return band_contrast(gauss_band(f["points/coords"][:], g))

    t0 = time.perf_counter()
    runs = {}
    for mesh in meshes:
        out = os.path.join(work, mesh)
        C.log(f"FE² biaxial on {mesh} Q4, {grains}-grain cells, {100 * strain:g} % in {steps} steps")
        factory = GemFactory(2e5, grains=grains, seed=1, heterogeneous=args.heterogeneous)
        curve, failure = C.fe2_biaxial_run(out, factory, sigma3=2e5, axial_strain=strain, steps=steps, mesh=mesh,
                                           mode="processes" if args.workers > 1 else "serial",
                                           workers=args.workers, save_cells="none", vtk=False)
        runs[mesh] = {"curve": curve, "failure": failure, "out": out}
        src = os.path.join(out, "gamma_max.png")
        if os.path.exists(src):
            shutil.copy(src, os.path.join(results, f"gamma_max_{mesh}.png"))

    C.plot_fe2_curves({f"{mesh} Q4": r["curve"] for mesh, r in runs.items()}, os.path.join(results, "curves.png"))

    ref = runs[meshes[-1]]["curve"]
    rows, record = [], {}
    for mesh, r in runs.items():
        c = r["curve"]
        k = int(np.argmax(c["q"]))
        n = min(len(c["q"]), len(ref["q"]))
        pre = slice(1, min(n, k + 1))
        diff = float(np.max(np.abs(c["q"][pre] / ref["q"][pre] - 1))) if n > 1 else float("nan")
        early = [i for i in range(1, n) if -c["eyy"][i] <= 0.01 + 1e-12]
        diff1 = float(np.max(np.abs(c["q"][early] / ref["q"][early] - 1))) if early else float("nan")
        record[mesh] = {"peak_q": float(c["q"][k]), "at": float(-c["eyy"][k]), "steps_done": len(c["q"]) - 1,
                        "max_rel_diff_to_finest_before_peak": diff,
                        "max_rel_diff_to_finest_to_1pc": diff1, "failure": r["failure"],
                        "newton_iterations": int(np.sum(c["iterations"])), "wall_time": float(c["wall_time"][-1]),
                        "band_contrast": final_band_contrast(r["out"]),
                        "localization": C.fe2_localization(r["out"], c),
                        "cells_apart": C.fe2_cells_apart(r["out"], c), "collapses": C.fe2_collapses(r["out"])}
        rows.append([mesh, f"{c['q'][k] / 1e6:.4f}", f"{100 * -c['eyy'][k]:.2f}", f"{len(c['q']) - 1} / {steps}",
                     f"{100 * diff1:.2f} %", f"{100 * diff:.2f} %", f"{record[mesh]['band_contrast']:.2f}",
                     C.fe2_localization_cell(record[mesh]["localization"]),
                     C.fe2_cells_apart_cell(record[mesh]["cells_apart"]),
                     C.fe2_collapses_cell(record[mesh]["collapses"]),
                     int(np.sum(c["iterations"])), f"{c['wall_time'][-1]:.0f}"])
    lines = [f"# FE² mesh study{' (quick)' if q else ''}{', heterogeneous cells' if args.heterogeneous else ''}", "",
             f"Rough platens, σ3 = 0.2 MPa, "
             + (f"a different random {grains}-grain GEM cell (seeds from 1) at every Gauss point, " if args.heterogeneous
                else f"one {grains}-grain GEM cell (seed 1) at every Gauss point, ")
             + f"{100 * strain:g} % in {steps} steps; "
             f"{C.fe2_builds_text({m: r['out'] for m, r in runs.items()})}; {time.strftime('%Y-%m-%d %H:%M')}; "
             f"{C.runs_time_text([r['wall_time'] for r in record.values()], t0)}.", "",
             C.md_table(["mesh", "peak q [MPa]", "at ε_y [%]", "steps done", f"max |Δq|/q to {meshes[-1]} up to ε_y = 1 %",
                         "the same up to the peak", "band contrast (end)",
                         "first loss of ellipticity at ε_y [%] (band angle; share lost: max, end)",
                         "cells come apart: most at a step", "collapsed cells followed: sub-steps (points)",
                         "Newton iterations", "wall [s]"], rows), "",
             *[f"- {m} stopped: {r['failure']}" for m, r in runs.items() if r["failure"]], "",
             "Read: up to 1 % the coarser meshes should approach the finest; beyond it the peak and the softening "
             "depend on the mesh (no regularisation of localisation, as in the paper). curves.png overlays the curves; "
             "gamma_max_<mesh>.png shows each mesh's shear-strain field at its last step. Loss of ellipticity: the first "
             "step where a Gauss point's cell tangent admits a shear band (yade_fe2.localization, the run's "
             "localization.csv), the mean band angle of those points to σ3, and the volume share of the specimen "
             "whose cells admit one (largest, and at the end). Cells come apart: Gauss points whose cell has no "
             "load-bearing contact left (zero stress and tangent, from the run's results.h5; see "
             "fe2_biaxial_study.py). Collapsed cells followed: sub-steps where Newton stalled at the smallest "
             "sub-step because a cell collapsed (its stress jumped by more than 0.1 of its pressure beyond its "
             "tangent's prediction), so the cells followed the iterates (yade_fe2.fe2.solver.Solver, collapse_jump), "
             "and the Gauss points of those cells.", ""]
    with open(os.path.join(results, "table.md"), "w") as f:
        f.write("\n".join(lines))
    C.write_json(record, os.path.join(results, "table.json"))
    print("\n".join(lines))


if __name__ == "__main__":
    main()

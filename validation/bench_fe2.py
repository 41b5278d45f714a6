"""FE² benchmark against the peer's own 2D case (YADE FEMxDEM ``biaxialSmooth``).

The peer's case: 50 mm × 100 mm, smooth platens, 8 × 16 elements with 2 × 2 Gauss points = 512
cells of 400 disks, 100 load steps of Δε = 1e-3. Measured on this kind of machine (2 processes,
2 cores; ``../shared/docs/peers.md``): about 92 s per load step, cells never checked for
equilibrium, convergence test ‖du‖/‖u‖ < 1e-2.

Ours at the same problem size: 8 × 16 Q4 (2 × 2 Gauss) = 512 GEM cells of 400 grains, every cell
in static equilibrium to 1e-8 at every macro iteration, macro force residual 1e-6, 2 worker
processes. The full run (hours for the peer) is measured on a reduced mesh with the same cells
and extrapolated by the number of points, since the cells dominate the cost (the macro layer at
full size is timed separately with an elastic law and added):

    step time(512 cells) ≈ macro time per step(8×16) + cell time per step(reduced) × 512 / points

Those first steps are before the peak, where the cells are cheapest; the peer's cost per step
does not change along the path (a fixed number of DEM steps per increment), ours grows past the
peak (rearrangements, cut-back macro steps). The **whole path**, the peer's 100 steps to 10 %
axial strain, is therefore measured too, on a 1 × 1 mesh (4 cells: smooth platens and identical
cells make the deformation homogeneous, so every cell of any mesh follows the same path), and
the extrapolated step time is scaled by its path factor (its mean step time over all steps
against its first steps):

    whole-path step time(512 cells) ≈ macro + cell time per step(reduced) × 512 / points × path factor

Writes ``validation/results/bench_fe2.md`` / ``.json``; ``--quick`` runs a smaller reduced
mesh and fewer steps (and the path to 2 % only). ``--grow-after N`` runs ours with the macro
solver's ``grow_after`` (off by default, and in every study), where cut-back sub-steps double
again after N converged ones, and writes ``bench_fe2[_quick]_growN.md`` / ``.json``;
``--cell-option KEY=VALUE`` (repeatable) runs ours with that setting of the cells' solver
(:class:`yade_fe2.gem.SolverOptions`, e.g. ``restart_first=false``), results to
``bench_fe2[_quick]_KEY.VALUE``.

Where Debian's python3-escript is installed (``esys.escript`` importable with its
``run-escript3`` environment), the same run also **measures** the peer on the reduced problem:
``validation/peer_study.py``'s ``compare()`` runs YADE FEMxDEM and ours on the reduced mesh and
steps, with the same worker count and the same 400-disk cell at every point (the peer's
prepareRVE.py recipe with a constant kn, imported into ours), and the measured ratio of their
wall times per step is printed beside the extrapolated one above (whose peer figure is the
92 s/step of peers.md and whose cells are ours). Machines of this kind differ (the peer's reduced
step has taken 5.6–15 s), so the peer's 512-cell step on *this* machine is also estimated from
its measured reduced step times 512 / points (its cost is its cells': on the machine of the
92 s, 16 × 5.56 s = 89 s), and both speed-ups are given against it too. ``--no-peer`` skips it;
without escript it is skipped with a note.
"""
import argparse
import os
import shutil
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import _common as C  # noqa: E402

PEER_STEP_TIME = 92.0  # s per load step, biaxialSmooth on 2 processes here (peers.md)
PEER_POINTS, PEER_GRAINS, PEER_STEPS = 512, 400, 100


#: The benchmark's problem beside mesh, steps and cells (``run_biaxial`` options), also for the
#: studies that rerun its paths.
PROBLEM = dict(sigma3=1e5, element="q4", smooth=True, tol=1e-6, vtk=False, hdf5=False, plots=False,
               save_cells="none")


def run(out, law, mesh, steps, grains, workers, factory=None, cell_options=None, **kw):
    """One run of the benchmark's problem (``kw``: more options of ``run_biaxial``, or others than
    :data:`PROBLEM`'s); GEM cells of seed 1 (with the solver settings ``cell_options``) unless
    ``factory`` is given. A run that stops (ConvergenceError) is returned with the steps it did
    and the reason (``stopped``)."""
    from yade_fe2.fe2 import law_factory, run_biaxial

    if os.path.isdir(out):
        shutil.rmtree(out)
    if factory is None and law == "gem":
        factory = law_factory("gem", PROBLEM["sigma3"], grains=grains, seed=1, cell_options=cell_options)
    from yade_fe2.curves import read_curve
    from yade_fe2.errors import ConvergenceError
    from yade_fe2.fe2.checkpoint import load_checkpoint

    t0 = time.perf_counter()
    try:
        summary = run_biaxial(out, law=law, factory=factory, axial_strain=1e-3 * steps, steps=steps, mesh=mesh,
                              mode="processes" if workers > 1 else "serial", workers=workers,
                              **dict(PROBLEM, **kw))
    except ConvergenceError as exc:  # a result of the benchmark: reported with the steps done
        C.log(f"  stopped: {exc}")
        saved = load_checkpoint(os.path.join(out, "checkpoint.pkl"))
        summary = {"stopped": str(exc), "points": len(saved["points"]),
                   "cutbacks": int(sum(r["cutbacks"] for r in saved["solver"]["records"])),
                   "followed_steps": C.fe2_followed_steps(out)[0]}
    curve = read_curve(os.path.join(out, "curve.csv"))
    if "stopped" in summary:
        k = int(curve["q"].argmax())
        summary.update(peak_deviator=float(curve["q"][k]), axial_strain_at_peak=float(-curve["eyy"][k]))
    summary["steps_done"] = len(curve["q"]) - 1
    wall = curve["wall_time"]
    summary["total_time"] = time.perf_counter() - t0
    summary["setup_time"] = summary["total_time"] - float(wall[-1])  # before the solver's clock starts
    summary["step_times"] = [float(b - a) for a, b in zip(wall[:-1], wall[1:])]
    summary["iterations_per_step"] = [int(i) for i in curve["iterations"][1:]]
    return summary


def reduced_peer(mesh, steps, workers, skip=False):
    """The peer and ours on the reduced problem, measured now (``peer_study.compare``), or why not."""
    if skip:
        return {"skipped": "--no-peer"}
    import peer_study

    if not peer_study.peer_available():
        return {"skipped": "python3-escript is not installed (apt-get install -y python3-escript)"}
    C.log(f"peer on the reduced problem: {mesh}, {steps} steps, {workers} processes (and ours on its cells)")
    try:
        r = peer_study.compare(mesh, steps, workers, work=os.path.join(C.WORK, "bench_fe2", "peer"))
    except Exception as exc:  # the peer is optional here: report, do not lose the benchmark
        C.log(f"  the peer run failed: {exc!r}")
        return {"skipped": f"the peer run failed: {exc!r}"}
    st = r["steps"][1:]
    return {"mesh": mesh, "points": r["problem"]["points"], "steps": steps, "workers": workers,
            "grains": r["problem"]["cell"]["grains"], "peer_step_time": r["peer"]["step_time"],
            "ours_step_time": r["ours"]["step_time"], "ratio": r["ratio_peer_over_ours"],
            "peer_iterations": [x["peer_iterations"] for x in st], "ours_iterations": [x["ours_iterations"] for x in st],
            "peer_cells_rel_unbalanced_max": max(x["peer_cells_rel_unbalanced_max"] for x in st),
            "ours_cells_rel_unbalanced_max": max(x["ours_cells_rel_unbalanced_max"] for x in st),
            "q_rel_diff_last": st[-1]["q_rel_diff"]}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="reduced mesh 1x2, 3 steps; the path to 2 %% only")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--no-peer", action="store_true", help="skip the measured peer run on the reduced problem")
    ap.add_argument("--grow-after", type=int, default=None,
                    help="run ours with the macro solver's grow_after (cut-back sub-steps double again after this "
                         "many converged ones; off by default, as in the studies); results to bench_fe2[_quick]_growN")
    ap.add_argument("--cell-option", action="append", default=[], metavar="KEY=VALUE",
                    help="run ours with this setting of the cells' solver (yade_fe2.gem.SolverOptions; repeatable; "
                         "the studies ran with the defaults); results to bench_fe2[_quick]_KEY.VALUE[-...]")
    args = ap.parse_args(argv)
    from yade_fe2.gem import SolverOptions

    cell_options = SolverOptions.parse(args.cell_option)
    mesh, steps = ("1x2", 3) if args.quick else ("2x4", 5)
    work = os.path.join(C.WORK, "bench_fe2")
    load = os.getloadavg()[0]
    build, started = C.solver_key(), time.strftime("%Y-%m-%d %H:%M")  # of the code that runs

    C.log(f"macro layer alone: 8x16 Q4, elastic law, {steps} steps")
    macro = run(os.path.join(work, "macro"), "elastic", "8x16", steps, PEER_GRAINS, 1)
    C.log(f"GEM cells: {mesh} Q4, {PEER_GRAINS}-grain cells, {steps} steps, {args.workers} workers")
    grow = {} if args.grow_after is None else {"grow_after": args.grow_after}
    gem = run(os.path.join(work, "gem"), "gem", mesh, steps, PEER_GRAINS, args.workers, cell_options=cell_options,
              **grow)

    path_steps = 20 if args.quick else PEER_STEPS
    C.log(f"whole path: 1x1 Q4, {PEER_GRAINS}-grain cells, {path_steps} steps, {args.workers} workers")
    path = run(os.path.join(work, "path"), "gem", "1x1", path_steps, PEER_GRAINS, args.workers,
               cell_options=cell_options, **grow)
    path_times = path["step_times"]
    done = path["steps_done"]
    whole = "whole path" if path_steps == PEER_STEPS else f"path to {path_steps / 10:g} %"
    path_factor = (sum(path_times) / done) / (sum(path_times[:steps]) / steps)

    macro_step = sum(macro["step_times"]) / steps
    gem_step = sum(gem["step_times"]) / steps
    points = gem["points"]
    solves = sum(gem["iterations_per_step"]) * points
    per_solve = sum(gem["step_times"]) * args.workers / solves
    full_step = macro_step + gem_step * PEER_POINTS / points
    ratio = PEER_STEP_TIME / full_step
    whole_step = macro_step + gem_step * PEER_POINTS / points * path_factor
    whole_ratio = PEER_STEP_TIME / whole_step
    slow = sorted(range(done), key=lambda k: -path_times[k])[:5]
    res = {"mesh": mesh, "points": points, "steps": steps, "workers": args.workers,
           "macro_step_time_8x16": macro_step, "gem_step_time": gem_step,
           "gem_iterations_per_step": gem["iterations_per_step"], "cell_solves": solves,
           "time_per_cell_solve": per_solve, "setup_time": gem["setup_time"],
           "extrapolated_step_time_512": full_step, "extrapolated_total_100_steps": full_step * PEER_STEPS,
           "peer_step_time": PEER_STEP_TIME, "speedup": ratio, "load_average": load,
           "path": {"mesh": "1x1", "points": path["points"], "steps": path_steps, "steps_done": done,
                    "stopped": path.get("stopped"), "step_times": path_times,
                    "iterations_per_step": path["iterations_per_step"], "cutbacks": path["cutbacks"],
                    "followed_steps": path["followed_steps"], "regrown_substeps": path.get("regrown_substeps"),
                    "peak_deviator": path["peak_deviator"],
                    "axial_strain_at_peak": path["axial_strain_at_peak"], "factor": path_factor},
           "extrapolated_step_time_512_whole_path": whole_step, "speedup_whole_path": whole_ratio,
           "build": build, "started": started, "grow_after": args.grow_after, "cell_options": cell_options}
    lines = [f"# FE² benchmark{' (quick)' if args.quick else ''}: the peer's biaxialSmooth size", "",
             f"Started {started}; {os.cpu_count()} cores, load average {load:.1f} at the start; "
             f"GEM build {res['build']}. Smooth platens, σ3 = 0.1 MPa, Δε = 1e-3 per step, one "
             f"{PEER_GRAINS}-grain cell (seed 1) at every point, cells to 1e-8, macro residual 1e-6, "
             f"{args.workers} worker processes"
             + ("" if args.grow_after is None else
                f"; cut-back sub-steps double again after {args.grow_after} converged ones (`--grow-after`)")
             + ("." if not cell_options else
                f"; cells' solver settings (`--cell-option`): {C.options_text(cell_options)}."), "",
             C.md_table(["quantity", "value"], [
                 ["reduced run", f"{mesh} Q4 = {points} cells, {steps} steps"],
                 ["Newton iterations per step", " ".join(map(str, gem["iterations_per_step"]))],
                 ["wall time per step (cells)", f"{gem_step:.2f} s"],
                 ["time per cell solve (core-seconds)", f"{1e3 * per_solve:.1f} ms"],
                 ["set-up: packing, consolidation, workers (before step 0)", f"{gem['setup_time']:.1f} s"],
                 ["macro layer alone, 8x16 Q4 (elastic law), per step", f"{macro_step:.3f} s"],
                 ["extrapolated step, 512 cells", f"{full_step:.1f} s"],
                 ["extrapolated 100 steps", f"{full_step * PEER_STEPS / 60:.1f} min"],
                 ["peer (FEMxDEM biaxialSmooth, 2 processes; peers.md, on the machine of its measurement)", f"{PEER_STEP_TIME:.0f} s per step"],
                 [f"speed-up over the peer, first {steps} steps (before the peak)", f"{ratio:.1f}x (goal 20x)"],
                 [f"{whole}: 1x1 Q4 = {path['points']} cells, {path_steps} steps to {path_steps / 10:g} % "
                  f"(peak at {100 * path['axial_strain_at_peak']:.2f} %)",
                  f"{done} steps done{' (stopped, see below)' if done < path_steps else ''} in "
                  f"{sum(path_times):.0f} s; mean step {sum(path_times) / done:.2f} s, first {steps} "
                  f"{sum(path_times[:steps]) / steps:.2f} s"],
                 [f"{whole}: Newton iterations, cut-backs, followed steps, regrown sub-steps",
                  f"{sum(path['iterations_per_step'])} ({sum(path['iterations_per_step']) / done:.1f} per step), "
                  f"{path['cutbacks']}, {path['followed_steps']}, {path.get('regrown_substeps', 0)}"],
                 [f"{whole}: slowest steps", ", ".join(f"{k + 1}: {path_times[k]:.1f} s" for k in slow)],
                 ["path factor (mean step over the first steps)", f"{path_factor:.1f}"],
                 [f"extrapolated step over the {whole}, 512 cells", f"{whole_step:.0f} s"],
                 [f"**speed-up over the peer, {whole}**", f"**{whole_ratio:.2f}x** (goal 20x)"],
             ]), "",
             "The peer's cells are not in equilibrium when read and its Newton test is 1e-2 on "
             "displacements; ours are in static equilibrium to 1e-8 at every iteration.", ""]
    if path.get("stopped"):
        lines += [f"The {whole} run stopped after {done} of {path_steps} steps: {path['stopped']} "
                  "Its path factor is that of the steps done (the steps it did not do are past the peak, "
                  "where steps cost the most, so the whole-path figures are optimistic).", ""]
    peer = reduced_peer(mesh, steps, args.workers, skip=args.no_peer)
    res["peer_reduced"] = peer
    if peer.get("ratio") is not None:
        # The peer's cost is its cells' (a fixed number of DEM steps each): its full-size step on
        # this machine is its reduced step times the points (on the machine of the 92 s, 16 x its
        # 5.56 s reduced step gave 89 s).
        peer_full = peer["peer_step_time"] * PEER_POINTS / peer["points"]
        res.update(peer_step_time_512_here=peer_full, speedup_here=peer_full / full_step,
                   speedup_whole_path_here=peer_full / whole_step)
        lines += [f"Measured in this run on the reduced problem ({peer['mesh']} = {peer['points']} cells of the peer's "
                  f"{peer['grains']}-disk RVE (prepareRVE.py recipe, constant kn) in both codes, {steps} steps, "
                  f"{args.workers} processes each; `validation/peer_study.py`):", "",
                  C.md_table(["quantity", "value"], [
                      ["peer (YADE FEMxDEM) wall time per step", f"{peer['peer_step_time']:.2f} s"],
                      ["ours on the same cells, wall time per step", f"{peer['ours_step_time']:.2f} s"],
                      ["**measured ratio peer / ours (same reduced problem)**", f"**{peer['ratio']:.2f}x**"],
                      ["extrapolated ratio above (512 cells, our cells, peer 92 s/step)", f"{ratio:.2f}x"],
                      [f"peer at 512 cells on this machine (its reduced step x {PEER_POINTS}/{peer['points']})",
                       f"{peer_full:.0f} s per step"],
                      [f"**speed-up over the peer on this machine: first {steps} steps / {whole}**",
                       f"**{res['speedup_here']:.2f}x / {res['speedup_whole_path_here']:.2f}x** (goal 20x)"],
                      ["peer's Newton iterations per step", " ".join(map(str, peer["peer_iterations"]))],
                      ["ours, Newton iterations per step (same cells)", " ".join(map(str, peer["ours_iterations"]))],
                      ["peer's cells: max relative unbalanced force when read", f"{peer['peer_cells_rel_unbalanced_max']:.2g}"],
                      ["ours: max relative unbalanced force", f"{peer['ours_cells_rel_unbalanced_max']:.2g}"],
                  ]), ""]
    else:
        lines += [f"Peer not measured in this run: {peer.get('skipped')}", ""]
    name = (("bench_fe2_quick" if args.quick else "bench_fe2") + ("" if args.grow_after is None else f"_grow{args.grow_after}")
            + C.options_tag(cell_options))
    C.write_results(name, lines, res)


if __name__ == "__main__":
    main()

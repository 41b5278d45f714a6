#!/usr/bin/python3
"""Cost of GEM element tests and of YADE DEM on the same cell, and the cost of one Newton
iteration against one sparse factorization as the cell grows.

    /usr/bin/python3 validation/bench_cell.py [--quick]

1. One 200-grain cell (pack seed 1), drained biaxial by GEM to 10 % axial strain in 100 steps at
   tol 1e-8 (:func:`yade_fe2.elementtests.biaxial`): wall time, Newton iterations per step,
   pseudo-transient (PTC) iterations, explicit relaxation steps, time per solve (the C++ ``solve``
   calls, timed from Python) and a least-squares split of it into iterations and relaxation steps,
   time in YADE candidate refreshes (:func:`yade_fe2.collider.candidate_pairs`, wrapped).
2. YADE DEM (:func:`yade_fe2.dem.biaxial`) on the same cell to the same strain at a halving
   sequence of inertial numbers; the rate at which halving changes the stress ratio by < 1 % up
   to the first peak.
3. For N = 50 ... 1600 (cells packed once, cached in validation/work/): time of one Newton
   iteration of a small mixed-control step against one SciPy ``splu`` (SuperLU, COLAMD) and one
   factorization and 4-column solve by the core's own sparse LU (the block LU of src/block_lu.hpp,
   through ``_core.sparse_lu_solve``) of the stick stiffness matrix assembled in Python from the
   same contacts (3N x 3N, the pattern of the core's matrix).
4. The floor: the 100 steps of 1. each as cheap as the one-iteration step of N = 200 in 3. (a force
   evaluation, one factorization and the tangent), against the DEM run of 2. at its
   rate-independent rate: how much faster than DEM a GEM converging in one iteration per step
   could be.

``--quick``: GEM and DEM to 3 % in 30 steps, DEM at 3 rates, N up to 400.
Results: a table on stdout, validation/results/bench_cell{,_quick}.md and .json.
"""
import argparse
import math
import os
import statistics
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import _common as C  # noqa: E402


class Timers:
    """Wraps the core's solve and YADE's candidate search to time them."""

    def __init__(self):
        from yade_fe2 import _core, gem

        self.solve_time = self.refresh_time = 0.0
        self.solves = self.refresh_calls = 0
        self._orig_solve = _core.GemCell.solve
        self._orig_pairs = gem.candidate_pairs
        timers = self

        def solve(core, *args):
            t0 = time.perf_counter()
            try:
                return timers._orig_solve(core, *args)
            finally:
                timers.solve_time += time.perf_counter() - t0
                timers.solves += 1

        def pairs(*args, **kw):
            t0 = time.perf_counter()
            try:
                return timers._orig_pairs(*args, **kw)
            finally:
                timers.refresh_time += time.perf_counter() - t0
                timers.refresh_calls += 1

        _core.GemCell.solve = solve
        gem.candidate_pairs = pairs

    def snapshot(self):
        return np.array([self.solve_time, self.solves, self.refresh_time, self.refresh_calls])

    def restore(self):
        from yade_fe2 import _core, gem

        _core.GemCell.solve = self._orig_solve
        gem.candidate_pairs = self._orig_pairs


def gem_run(cell, axial_strain, steps, tol):
    from yade_fe2 import elementtests
    from yade_fe2.errors import ConvergenceError
    from yade_fe2.gem import SolverOptions

    timers = Timers()
    per_step = []
    last = [timers.snapshot()]

    def progress(row):
        snap = timers.snapshot()
        d = snap - last[0]
        last[0] = snap
        per_step.append({"step": row["step"], "axial": -row["eyy"], "ratio": row["stress_ratio"],
                         "iterations": int(row["iterations"]), "damped": int(row["damped_iterations"]),
                         "relax": int(row["relaxation_steps"]),
                         "substeps": int(row["substeps"]), "time": row["step_time"], "solve_time": d[0],
                         "solves": int(d[1]), "refresh_time": d[2], "refreshes": int(d[3])})
        if row["step"] and (row["step"] % 5 == 0 or row["step_time"] > 2):
            C.log(f"  GEM step {row['step']}/{row['total_steps']}: -eyy {100 * -row['eyy']:.2f} %, "
                  f"R {row['stress_ratio']:.4f}, it {int(row['iterations'])}, damped {row['damped_iterations']}, "
                  f"{row['step_time']:.2f} s")

    out = os.path.join(C.WORK, "bench_gem200")
    failure = None
    C.log(f"GEM biaxial of 200 grains to {100 * axial_strain:g} % in {steps} steps, tol {tol:g} ...")
    t0 = time.perf_counter()
    try:
        res = elementtests.biaxial(cell, axial_strain, steps, options=SolverOptions(tol=tol), out=out,
                                   progress=progress)
    except ConvergenceError as exc:
        res = exc.result
        failure = {"step": exc.step, "where": exc.where, "message": str(exc)}
        C.log(f"  GEM FAILED: {exc}")
    finally:
        timers.restore()
    elapsed = time.perf_counter() - t0  # the whole test: rows, checkpoints, CSV, PNG, JSON
    steps_log = per_step[1:]  # row 0: the consolidation, not a test step
    return res, steps_log, per_step[0], failure, elapsed


def stick_stiffness(cell, regularization=1e-10):
    """The stick stiffness matrix K (3N x 3N, DOFs ux, uy, r dθ) of the cell's contacts,
    ``Σ Bᵀ diag(kn, kt) B`` with ``[u]n = n·(uj - ui)``, ``[u]t = t·(uj - ui) - wi - wj``."""
    import scipy.sparse as sp

    c, m = cell.contacts, cell.material
    l = cell.branch_vectors()
    n = l / np.linalg.norm(l, axis=1)[:, None]
    t = np.column_stack([-n[:, 1], n[:, 0]])
    M = len(c)
    z = np.zeros(M)
    # B rows (normal, tangential) over the 6 DOFs (ui, vi, wi, uj, vj, wj)
    Bn = np.column_stack([-n[:, 0], -n[:, 1], z, n[:, 0], n[:, 1], z])
    Bt = np.column_stack([-t[:, 0], -t[:, 1], -np.ones(M), t[:, 0], t[:, 1], -np.ones(M)])
    Ke = m.kn * Bn[:, :, None] * Bn[:, None, :] + m.kt * Bt[:, :, None] * Bt[:, None, :]
    dofs = np.column_stack([3 * c.i, 3 * c.i + 1, 3 * c.i + 2, 3 * c.j, 3 * c.j + 1, 3 * c.j + 2])
    rows = np.repeat(dofs, 6, axis=1).ravel()
    cols = np.tile(dofs, (1, 6)).ravel()
    ndof = 3 * cell.n_grains
    K = sp.coo_matrix((Ke.ravel(), (rows, cols)), shape=(ndof, ndof)).tocsc()
    return (K + regularization * m.kn * sp.identity(ndof, format="csc")).tocsc()


def median_time(fn, repeat):
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def scaling(ns):
    from scipy.sparse.linalg import splu

    from yade_fe2 import _core
    from yade_fe2.gem import GemCell

    rows = []
    for n in ns:
        cell = C.cached_cell(n, 1)
        g = GemCell(cell)
        s3 = -g.stress[0]
        g.step(np.zeros(3), (True, True, True), [-s3, -s3, 0.0])
        de, mask, target = [0.0, -1e-5, 0.0], (True, False, True), [-s3, 0.0, 0.0]
        probe = g.copy().trial(de, mask, target)
        repeat = max(3, min(30, int(2000 // n)))
        t_step = median_time(lambda: g.copy().trial(de, mask, target), repeat)
        t_zero = median_time(lambda: g.copy().trial(np.zeros(3)), repeat)  # 0 iterations: evaluation + tangent
        t_copy = median_time(lambda: g.copy(), repeat)
        it = probe.iterations
        per_iter = (t_step - t_zero) / it if it else float("nan")
        K = stick_stiffness(g.cell())
        t_lu = median_time(lambda: splu(K, permc_spec="COLAMD"), repeat)
        lu = splu(K, permc_spec="COLAMD")
        rhs = np.random.default_rng(0).standard_normal((K.shape[0], 4))
        t_solve = median_time(lambda: lu.solve(rhs), repeat)
        t_core = median_time(lambda: _core.sparse_lu_solve(K, rhs), repeat)
        by_block = _core.sparse_lu_solve(K, rhs)[1]
        row = {"N": n, "contacts": len(g.cell().contacts), "ndof": K.shape[0], "nnz": int(K.nnz),
               "lu_nnz": int(lu.L.nnz + lu.U.nnz), "iterations": it, "damped": probe.damped_iterations,
               "step_time": t_step - t_copy, "zero_step_time": t_zero - t_copy, "per_iteration": per_iter,
               "splu": t_lu, "lu_solve_4rhs": t_solve, "ratio": per_iter / t_lu,
               "core_lu": t_core, "core_lu_by_block": bool(by_block)}
        C.log(f"  N = {n}: {it} Newton iterations in {1e3 * (t_step - t_copy):.2f} ms, "
              f"{1e3 * per_iter:.3f} ms/iteration; splu {1e3 * t_lu:.3f} ms (ratio {row['ratio']:.2f}), "
              f"core LU {1e3 * t_core:.3f} ms")
        rows.append(row)
    return rows


def floor_figures(scale, steps, dem_run, gem_solver):
    """The cost floor of a GEM curve of ``steps`` steps: each step at least as dear as the
    one-iteration step of the 200-grain cell in ``scale`` (a force evaluation, a factorization
    and the tangent), against the DEM run at the rate-independent rate; None without either."""
    row = next((r for r in scale if r["N"] == 200), None)
    if row is None or dem_run is None:
        return None
    s = dem_run["summary"]
    floor = steps * row["step_time"]
    dem_solver = s["wall_time"] - s["record_time"]
    return {"step_time": row["step_time"], "floor": floor, "dem_solver": dem_solver,
            "dem_over_floor": dem_solver / floor, "gem_over_floor": gem_solver / floor}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="3 %% strain, 3 DEM rates, N <= 400")
    ap.add_argument("--tol", type=float, default=1e-8)
    args = ap.parse_args(argv)
    quick = args.quick
    axial_strain, steps = (0.03, 30) if quick else (0.10, 100)
    rates = (1.6e-3, 8e-4, 4e-4, 2e-4) if quick else (3.2e-3, 1.6e-3, 8e-4, 4e-4, 2e-4, 1e-4, 5e-5)
    ns = (50, 100, 200, 400) if quick else (50, 100, 200, 400, 800, 1600)
    t_all = time.perf_counter()
    build = C.solver_key()
    load = os.getloadavg()[0]

    cell = C.cached_cell(200, 1)
    from yade_fe2.yadeenv import import_yade

    import_yade()  # YADE's start-up (2 s) is neither code's: a cached cell would leave it to GEM's first refresh
    gem_res, log, prep, failure, gem_elapsed = gem_run(cell, axial_strain, steps, args.tol)
    gs = gem_res["summary"]
    it = np.array([s["iterations"] for s in log])
    damped = np.array([s["damped"] for s in log])
    st = np.array([s["time"] for s in log])
    solve_t = sum(s["solve_time"] for s in log)
    solves = sum(s["solves"] for s in log)
    refresh_t = sum(s["refresh_time"] for s in log)
    refreshes = sum(s["refreshes"] for s in log)
    relax = np.array([s["relax"] for s in log])
    clean = [s for s in log if s["damped"] == 0 and s["relax"] == 0 and s["iterations"]]
    per_newton = (sum(s["solve_time"] for s in clean) / sum(s["iterations"] for s in clean)) if clean else math.nan
    # cost of one iteration and of one relaxation step: least squares of the steps' solve times
    fit_rows = [s for s in log if s["solves"]]
    if relax.any() and len(fit_rows) >= 3:
        A = np.array([[s["iterations"], s["relax"], s["solves"]] for s in fit_rows], float)
        cost = np.linalg.lstsq(A, np.array([s["solve_time"] for s in fit_rows]), rcond=None)[0]
    else:
        cost = np.full(3, math.nan)
    k_peak = C.first_peak(gem_res["curve"])
    pre = [s for s in log if s["step"] <= k_peak]
    post = [s for s in log if s["step"] > k_peak]

    C.log("DEM rate study on the same cell ...")
    runs, halving = C.dem_rate_study(cell, rates, axial_strain, n_records=100, label="200 grains")
    chosen = C.rate_independent(halving)

    C.log("Newton iteration vs sparse factorization ...")
    scale = scaling(ns)

    # -- report --------------------------------------------------------------------------------
    lines = [f"# GEM cell benchmark{' (quick)' if quick else ''}", "",
             f"200-grain cell (pack seed 1), drained biaxial to {100 * axial_strain:g} % axial strain in {steps} steps, "
             f"tol {args.tol:g}, σ3 = {gs['lateral_stress']:.6g} Pa; one thread; GEM build {build}; "
             f"{time.strftime('%Y-%m-%d %H:%M')}; load average at the start {load:.1f} on {os.cpu_count()} cores "
             "(other jobs share the machine: timings are indicative).", ""]
    gem_rows = [
        ("steps done", f"{gs['steps_done']} / {steps}" + (f" (FAILED at step {failure['step']}: {failure['where']})" if failure else "")),
        ("solver time (the consolidation and the steps' solves, without rows or files)", f"{gs['wall_time']:.2f} s"),
        ("elapsed, whole test (with the curve's rows, checkpoints, CSV, PNG, JSON)", f"{gem_elapsed:.2f} s"),
        ("wall time of the steps", f"{st.sum():.2f} s ({st[:len(pre)].sum():.2f} s up to the first peak at step {k_peak}, "
                                    f"{st[len(pre):].sum():.2f} s after)"),
        ("time per step: median / max", f"{1e3 * np.median(st):.1f} ms / {st.max():.2f} s"),
        ("iterations (Newton + PTC) per step: mean / max", f"{it.mean():.1f} / {it.max()}"),
        ("  up to the peak / after", f"{np.mean([s['iterations'] for s in pre]):.1f} / "
                                     f"{np.mean([s['iterations'] for s in post]) if post else float('nan'):.1f}"),
        ("pseudo-transient (PTC) iterations: total / steps with any", f"{damped.sum()} / {np.count_nonzero(damped)} of {len(log)}"),
        ("  per step: up to the peak / after", f"{np.mean([s['damped'] for s in pre]):.0f} / "
                                                f"{np.mean([s['damped'] for s in post]) if post else float('nan'):.0f}"),
        ("explicit relaxation steps: total / steps with any", f"{relax.sum()} / {np.count_nonzero(relax)} of {len(log)}"),
        ("  per step: up to the peak / after", f"{np.mean([s['relax'] for s in pre]):.0f} / "
                                                f"{np.mean([s['relax'] for s in post]) if post else float('nan'):.0f}"),
        ("substeps (halvings) total", f"{sum(s['substeps'] for s in log)} for {len(log)} steps"),
        ("core solve calls / time in them", f"{solves} / {solve_t:.2f} s ({1e3 * solve_t / max(solves, 1):.2f} ms per solve)"),
        ("time per Newton iteration (steps without PTC or relaxation)", f"{1e3 * per_newton:.3f} ms"),
        ("fitted cost: per iteration / per relaxation step / per solve call",
         f"{1e3 * cost[0]:.3f} ms / {1e6 * cost[1]:.1f} µs / {1e3 * cost[2]:.2f} ms"),
        ("YADE candidate refreshes (in steps) / time", f"{refreshes} / {refresh_t:.3f} s "
                                                       f"({1e3 * refresh_t / max(refreshes, 1):.1f} ms each)"),
        ("  initial refresh + consolidation (row 0)", f"{prep['refresh_time']:.3f} s refresh, {prep['time']:.3f} s total"),
        ("Python overhead (steps - solves - refreshes)", f"{st.sum() - solve_t - refresh_t:.2f} s"),
        ("E, ν (fit over 2.5e-4) / initial tangent", f"{gs['young'] / 1e6:.4g} MPa, {gs['poisson']:.4f} / "
                                                     f"{gs['young_tangent'] / 1e6:.4g} MPa, {gs['poisson_tangent']:.4f}"),
        ("peak σ1/σ3 (φ mobilised) at", f"{gs['peak_stress_ratio']:.4f} ({gs['peak_friction_deg']:.2f}°) at "
                                        f"{100 * gs['peak_axial_strain']:.2f} %"),
    ]
    lines += ["## GEM", "", C.md_table(["quantity", "value"], gem_rows), ""]
    dem_rows = []
    for I in sorted(runs, reverse=True):
        s = runs[I]["summary"]
        dem_rows.append([f"{I:.3g}", f"{s['strain_rate']:.3g}", s["dem_steps"], f"{s['wall_time']:.1f}",
                         f"{s['record_time']:.1f}",
                         f"{s['young'] / 1e6:.4g}", f"{s['poisson']:.4f}", f"{s['peak_stress_ratio']:.4f}",
                         f"{100 * s['peak_axial_strain']:.2f}", f"{s['max_lateral_error']:.1e}",
                         f"{s['wall_time'] - s['record_time']:.1f}",
                         f"{gs['wall_time'] / (s['wall_time'] - s['record_time']):.1f}",
                         f"{gem_elapsed / s['wall_time']:.1f}"])
    lines += ["## YADE DEM, same cell, same strain", "",
              C.md_table(["I", "rate [1/s]", "DEM steps", "wall [s]", "of which rows [s]", "E [MPa]", "ν",
                          "peak R", "at [%]",
                          "max |σxx+σ3|/σ3", "solver [s]", "GEM solver / DEM solver",
                          "GEM elapsed / DEM wall"], dem_rows), "",
              "'of which rows': reading the YADE scene for the curve's rows (contacts, stress, fabric; "
              "yade_fe2.yadeio.cell_from_scene); 'solver': the wall time without them (the scene's set-up, "
              "its consolidation and the DEM steps), compared with GEM's solver time (its rows are not in it "
              "either); 'GEM elapsed / DEM wall': the two whole tests, rows and GEM's files included.", "",
              "Halving the rate: max relative change of σ1/σ3 up to the first peak of the slower run", "",
              C.md_table(["I", "I/2", "first peak (slower) at [%]", "R there", "max change"],
                         [[f"{h['fast']:.3g}", f"{h['slow']:.3g}", f"{100 * h['first_peak_strain']:.2f}",
                           f"{h['first_peak_ratio']:.4f}", f"{100 * h['max_change_to_peak']:.3f} %"] for h in halving]), "",
              f"Largest rate whose halving changes σ1/σ3 by < 1 % up to the first peak: I = {chosen}"
              + (f" (DEM solver {runs[chosen]['summary']['wall_time'] - runs[chosen]['summary']['record_time']:.2f} s "
                 f"vs GEM solver {gs['wall_time']:.2f} s; whole tests: DEM {runs[chosen]['summary']['wall_time']:.2f} s "
                 f"vs GEM {gem_elapsed:.2f} s)" if chosen else ""), ""]
    floor = floor_figures(scale, steps, runs.get(chosen), gs["wall_time"])
    if floor:
        lines += [f"**The floor.** A GEM step that factorizes its stiffness once costs at least a force "
                  f"evaluation, that factorization and the tangent (the one-iteration step of N = 200 in the last "
                  f"table: {1e3 * floor['step_time']:.2f} ms on this cell; a step that reused an older "
                  f"factorization could cost less). {steps} such steps take {floor['floor']:.2f} s: a GEM that "
                  f"converged every step in one "
                  f"Newton iteration would be at most {floor['dem_over_floor']:.1f}× faster than the DEM run above "
                  f"(solver {floor['dem_solver']:.2f} s). The GEM solver took {gs['wall_time']:.2f} s, "
                  f"{floor['gem_over_floor']:.1f}× the floor.", ""]
    lines += ["## Newton iteration vs one sparse factorization", "",
              "Mixed-control step of -1e-5 axial strain from the isotropic equilibrium; per iteration = "
              "(step time - time of a zero step) / iterations. `splu`: SciPy SuperLU (COLAMD) of the stick "
              "stiffness assembled in Python from the same contacts; `core LU`: the core's own sparse LU "
              "of that matrix, its analysis, factorization and a 4-column solve with the conversions "
              "from and to SciPy (`_core.sparse_lu_solve`; 'block': the block LU did it, else KLU).", "",
              C.md_table(["N", "contacts", "3N", "nnz K", "nnz L+U", "Newton it.", "step [ms]", "zero step [ms]",
                          "per iteration [ms]", "splu [ms]", "LU solve 4 rhs [ms]", "iteration / splu",
                          "core LU + solve [ms]"],
                         [[r["N"], r["contacts"], r["ndof"], r["nnz"], r["lu_nnz"], r["iterations"],
                           f"{1e3 * r['step_time']:.2f}", f"{1e3 * r['zero_step_time']:.2f}",
                           f"{1e3 * r['per_iteration']:.3f}", f"{1e3 * r['splu']:.3f}",
                           f"{1e3 * r['lu_solve_4rhs']:.3f}", f"{r['ratio']:.2f}",
                           f"{1e3 * r['core_lu']:.3f} ({'block' if r['core_lu_by_block'] else 'KLU'})"]
                          for r in scale]), "",
              f"Total bench time {time.perf_counter() - t_all:.0f} s."]
    if failure:
        lines += ["", "## Solver failure", "", f"step {failure['step']} ({failure['where']}):", "",
                  "    " + failure["message"]]
    text = "\n".join(lines)
    print(text)
    name = "bench_cell_quick" if quick else "bench_cell"
    os.makedirs(C.RESULTS, exist_ok=True)
    with open(os.path.join(C.RESULTS, name + ".md"), "w") as f:
        f.write(text + "\n")
    C.write_json({"build": build, "gem_summary": {k: v for k, v in gs.items() if k != "initial_tangent"}, "gem_steps": log,
                  "gem_failure": failure, "gem_elapsed": gem_elapsed, "dem": {str(I): runs[I]["summary"] for I in runs}, "halving": halving,
                  "rate_independent_I": chosen, "scaling": scale, "floor": floor},
                 os.path.join(C.RESULTS, name + ".json"))
    return 0


if __name__ == "__main__":
    sys.exit(main())

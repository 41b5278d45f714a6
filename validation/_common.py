"""Helpers shared by the validation scripts: cached packed cells, DEM rate studies, curve
comparison. Run with Debian's /usr/bin/python3 (YADE is built for it)."""
from __future__ import annotations

import glob
import json
import os
import pickle
import sys
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
WORK = os.path.join(HERE, "work")        # git-ignored cache
RESULTS = os.path.join(HERE, "results")  # committed outputs
if glob.glob(os.path.join(os.path.dirname(HERE), "yade_fe2", "_core*.so")):
    # a working tree with its extension built in place is used as it is; otherwise (a fresh
    # clone) the installed yade_fe2 runs
    sys.path.insert(0, os.path.dirname(HERE))
os.environ.setdefault("OMP_NUM_THREADS", "1")  # repeatable YADE runs


def log(*args):
    print(*args, file=sys.stderr, flush=True)


def cached_cell(n, seed=1):
    """The paper's cell of ``n`` grains (diameters 0.3–0.6 mm, 0.2 MPa), packed by YADE once and
    cached under validation/work/."""
    from yade_fe2.cell import Cell
    from yade_fe2.packing import pack_cell

    os.makedirs(WORK, exist_ok=True)
    path = os.path.join(WORK, f"cell{n}_s{seed}.npz")
    if os.path.exists(path):
        return Cell.load(path)
    log(f"packing {n} grains (seed {seed}) with YADE ...")
    t0 = time.perf_counter()
    cell = pack_cell(n, seed=seed)
    cell.save(path)
    log(f"  packed in {time.perf_counter() - t0:.1f} s -> {path}")
    return cell


def axial(curve):
    return -np.asarray(curve["eyy"])


def first_peak(curve, drop=0.03):
    """Index of the first peak of the stress ratio: the running maximum before the ratio first
    falls more than ``drop`` (relative) below it; the global maximum if it never does."""
    r = np.asarray(curve["stress_ratio"])
    best = 0
    for k in range(len(r)):
        if r[k] > r[best]:
            best = k
        elif r[k] < (1 - drop) * r[best]:
            return best
    return int(np.nanargmax(r))


def at_strain(curve, strains, column="stress_ratio"):
    """``column`` interpolated at axial strains ``strains`` (NaN beyond the curve)."""
    e = axial(curve)
    return np.interp(strains, e, np.asarray(curve[column]), left=np.nan, right=np.nan)


def max_rel_diff(a, b, upto, column="stress_ratio", n=400):
    """Max of ``|a - b| / b`` in ``column`` over axial strains (0, upto]."""
    grid = np.linspace(0, upto, n + 1)[1:]
    va, vb = at_strain(a, grid, column), at_strain(b, grid, column)
    ok = np.isfinite(va) & np.isfinite(vb)
    return float(np.max(np.abs(va[ok] - vb[ok]) / np.abs(vb[ok]))) if ok.any() else float("nan")


def dem_rate_study(cell, inertial_numbers, axial_strain, n_records=100, label=""):
    """YADE DEM drained biaxial of ``cell`` at each inertial number (a halving sequence, fastest
    first). Returns ``{I: result}`` and the table of the halving test: for each pair (I, I/2),
    the max relative change of the stress ratio up to the first peak of the slower run."""
    from yade_fe2 import dem

    runs = {}
    for I in inertial_numbers:
        log(f"DEM {label} I = {I:.3g} to {100 * axial_strain:g} % ...")
        res = dem.biaxial(cell, axial_strain=axial_strain, inertial_number=I, n_records=n_records)
        s = res["summary"]
        log(f"  {s['dem_steps']} DEM steps in {s['wall_time']:.1f} s, E = {s['young'] / 1e6:.4g} MPa, "
            f"ν = {s['poisson']:.4f}, peak R = {s['peak_stress_ratio']:.4f} at {100 * s['peak_axial_strain']:.2f} %")
        runs[I] = res
    table = []
    Is = sorted(runs, reverse=True)
    for fast, slow in zip(Is, Is[1:]):
        a, b = runs[fast]["curve"], runs[slow]["curve"]
        k = first_peak(b)
        upto = float(axial(b)[k])
        table.append({"fast": fast, "slow": slow, "first_peak_strain": upto,
                      "first_peak_ratio": float(b["stress_ratio"][k]),
                      "max_change_to_peak": max_rel_diff(a, b, upto)})
    return runs, table


def rate_independent(table, limit=0.01):
    """The largest inertial number whose halving changes the stress ratio by < ``limit`` up to
    the first peak (None if none does)."""
    good = [row["fast"] for row in table if row["max_change_to_peak"] < limit]
    return max(good) if good else None


_KEY = []


def solver_key():
    """Short hash of the GEM build (the C++ extension and gem.py) when first asked (the GEM core
    is under development: results are tagged with it)."""
    if not _KEY:
        import hashlib

        import yade_fe2._core as core
        import yade_fe2.gem as gem

        h = hashlib.sha1()
        for path in (core.__file__, gem.__file__):
            with open(path, "rb") as f:
                h.update(f.read())
        _KEY.append(h.hexdigest()[:10])
    return _KEY[0]


def macro_key():
    """Short hash of the FE² macro solver (yade_fe2/fe2/solver.py), kept beside the GEM build in
    an FE² run's ``builds.json``: its rules for stalled Newton iterations change the post-peak
    path too. Until 2026-12-21 the solver was in yade_fe2/fe2/model.py, and runs made before
    carry that file's hash (model.py cd2be6b7e9 holds the same solver as solver.py 051eb49ca0)."""
    import hashlib

    import yade_fe2.fe2.solver as solver

    with open(solver.__file__, "rb") as f:
        return hashlib.sha1(f.read()).hexdigest()[:10]


def build_work_folder(name, fresh=False):
    """``validation/work/<name>_<solver_key()>``, created (emptied first if ``fresh``): a study's
    cache of runs made by the current GEM build, so a rebuilt core starts afresh."""
    import shutil

    work = os.path.join(WORK, f"{name}_{solver_key()}")
    if fresh and os.path.isdir(work):
        shutil.rmtree(work)
    os.makedirs(work, exist_ok=True)
    return work


def cached_run(path, compute):
    """The pickled result in ``path`` if it is there, else ``compute()``'s, saved there
    atomically: a study's cache of one run that does not depend on the GEM build (a DEM test)."""
    if os.path.exists(path):
        with open(path, "rb") as f:
            return pickle.load(f)
    result = compute()
    with open(path + ".tmp", "wb") as f:
        pickle.dump(result, f)
    os.replace(path + ".tmp", path)
    return result


def element_test(test, *args, **kw):
    """``test(*args, **kw)`` (an element test of :mod:`yade_fe2.elementtests`) as
    ``{"curve", "summary", "failure"}``: a test that stops gives its converged rows and its
    ConvergenceError's message (logged)."""
    from yade_fe2.errors import ConvergenceError

    try:
        res, failure = test(*args, **kw), None
    except ConvergenceError as exc:
        res, failure = exc.result, str(exc)
        log(f"  GEM FAILED: {exc}")
    return {"curve": res["curve"], "summary": res["summary"], "failure": failure}


def element_study_args(doc, quick_help, argv):
    """The command line of an element-test study (``--quick``, ``--fresh``, ``--results``), its
    description the first line of ``doc``; returns the parsed arguments of ``argv``."""
    import argparse

    ap = argparse.ArgumentParser(description=doc.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help=quick_help)
    ap.add_argument("--fresh", action="store_true", help="recompute the cached runs")
    ap.add_argument("--results", default=None, help="results folder (default validation/results/)")
    return ap.parse_args(argv)


def dem_work_folder(name, fresh=False):
    """``validation/work/<name>_dem``, created (emptied first if ``fresh``): a study's cache of DEM
    runs, which do not depend on the GEM build (:func:`cached_run`)."""
    import shutil

    work = os.path.join(WORK, f"{name}_dem")
    if fresh and os.path.isdir(work):
        shutil.rmtree(work)
    os.makedirs(work, exist_ok=True)
    return work


def write_json(obj, path):
    os.makedirs(os.path.dirname(path), exist_ok=True)
    with open(path, "w") as f:
        json.dump(obj, f, indent=1, default=float)


def md_table(header, rows):
    out = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    out += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(out)


# ---------------------------------------------------------------------------------------------
# Cell-level studies of issue 5 (structure_study, particle_count_study, spring_study, report)

PAPER_NS = (50, 100, 200, 400, 800, 1600)   # grain counts of the paper's cells (§4)
PAPER_SEEDS = (1, 2, 3, 4, 5)               # five random cells per N


def material_cell(n, seed, material, p0=2e5):
    """Like :func:`cached_cell` but packed with ``material`` (springs) at ``p0``; cached under
    validation/work/ by its parameters (the default material and p0 share cached_cell's file)."""
    from yade_fe2.cell import Cell, Material
    from yade_fe2.packing import pack_cell

    if material == Material() and p0 == 2e5:
        return cached_cell(n, seed)
    os.makedirs(WORK, exist_ok=True)
    m = material
    path = os.path.join(WORK, f"cell{n}_s{seed}_kn{m.kn:g}_kt{m.kt:g}_phi{m.friction_deg:g}_p{p0:g}.npz")
    if os.path.exists(path):
        return Cell.load(path)
    log(f"packing {n} grains (seed {seed}, kn {m.kn:g}, kt {m.kt:g}, p0 {p0:g}) with YADE ...")
    t0 = time.perf_counter()
    cell = pack_cell(n, seed=seed, material=m, p0=p0)
    cell.save(path + ".tmp.npz")
    os.replace(path + ".tmp.npz", path)
    log(f"  packed in {time.perf_counter() - t0:.1f} s -> {path}")
    return cell


def machine():
    """Cores, load average and date, for the record of a run."""
    import platform

    try:
        load = " / ".join(f"{x:.2f}" for x in os.getloadavg())
    except OSError:
        load = "?"
    return {"cores": os.cpu_count(), "load_1_5_15": load, "host": platform.node(),
            "date": time.strftime("%Y-%m-%d %H:%M %Z"), "python": sys.executable,
            "omp_threads": os.environ.get("OMP_NUM_THREADS", "")}


def mean_std(values):
    """Mean and sample standard deviation of the finite values (NaN if none / one)."""
    v = np.asarray([x for x in values if x is not None and np.isfinite(x)], float)
    if not len(v):
        return float("nan"), float("nan")
    return float(v.mean()), float(v.std(ddof=1)) if len(v) > 1 else float("nan")


def read_json(path, default=None):
    if os.path.exists(path):
        with open(path) as f:
            return json.load(f)
    return default


def write_json_atomic(obj, path):
    write_json(obj, path + ".tmp")
    os.replace(path + ".tmp", path)


def runs_time_text(run_times, t0):
    """The compute time of a study's FE² runs (each run's own clock, its resumes included) and of
    this invocation (which only redoes what is not done yet), as text."""
    return (f"runs' wall time {sum(run_times):.0f} s in all (each run's own clock, resumes included; "
            f"this invocation {time.perf_counter() - t0:.0f} s)")


def finish_study(result, path, md, script, argv, t0):
    """Complete a study's ``result`` with its wall time, machine and command line, write it to
    ``path`` (atomically), log the markdown ``md`` and return the result."""
    result.update({"wall_time": time.perf_counter() - t0, "machine": machine(),
                   "command": f"/usr/bin/python3 validation/{script} " + " ".join(argv if argv is not None else sys.argv[1:])})
    write_json_atomic(result, path)
    log(md)
    return result


def options_tag(options):
    """A results file's suffix for cell solver settings: ``_KEY.VALUE[-KEY.VALUE...]`` ('' for none)."""
    return "" if not options else "_" + "-".join(f"{k}.{v}" for k, v in options.items())


def options_text(options):
    """Cell solver settings for a results header: ```KEY=VALUE`, ...``."""
    return ", ".join(f"`{k}={v}`" for k, v in options.items())


def write_results(name, lines, result, results=None):
    """Write a benchmark's report lines to ``<results>/<name>.md`` and its ``result`` to
    ``.json`` (``results``: default :data:`RESULTS`), and print the report."""
    results = results or RESULTS
    os.makedirs(results, exist_ok=True)
    with open(os.path.join(results, name + ".md"), "w") as f:
        f.write("\n".join(lines))
    write_json(result, os.path.join(results, name + ".json"))
    print("\n".join(lines))


def parse_ints(text):
    return tuple(int(x) for x in str(text).split(",") if x.strip())


def parse_floats(text):
    return tuple(float(x) for x in str(text).split(",") if x.strip())


def fmt(x, spec=".4g"):
    return "—" if x is None or not np.isfinite(x) else format(x, spec)


def pinned_solver_tree(commit=None):
    """A private build of the package at a git commit, under validation/work/solver_<sha>/.

    The studies of issue 5 pin their solver this way: other engineers rebuild the working tree's
    extension in place while they run, which would mix solver builds within one study. The
    commit is ``commit``, else ``$VALIDATION_SOLVER``, else HEAD; ``worktree`` uses the working
    tree as it is. The tree is extracted by ``git archive`` and built once (about 1 minute)."""
    import subprocess

    commit = commit or os.environ.get("VALIDATION_SOLVER", "HEAD")
    if commit == "worktree":
        return None
    root = os.path.dirname(HERE)
    sha = subprocess.run(["git", "-C", root, "rev-parse", "--short", commit], capture_output=True, text=True,
                         check=True).stdout.strip()
    tree = os.path.join(WORK, f"solver_{sha}")
    ok = os.path.join(tree, ".built")
    if not os.path.exists(ok):
        log(f"building the solver of commit {sha} in {tree} (once) ...")
        os.makedirs(tree, exist_ok=True)
        files = [f for f in ("setup.py", "setup.cfg", "pyproject.toml", "src", "yade_fe2")
                 if subprocess.run(["git", "-C", root, "cat-file", "-e", f"{sha}:{f}"]).returncode == 0]
        archive = subprocess.run(["git", "-C", root, "archive", sha, *files], capture_output=True, check=True).stdout
        subprocess.run(["tar", "-x", "-C", tree], input=archive, check=True)
        subprocess.run([sys.executable, "setup.py", "-q", "build_ext", "--inplace"], cwd=tree, check=True,
                       stdout=subprocess.DEVNULL)
        open(ok, "w").close()
    return tree, sha


def pin_solver(commit=None):
    """Put the pinned solver tree (:func:`pinned_solver_tree`) first on sys.path, before yade_fe2
    is imported; sets ``$VALIDATION_SOLVER`` to its sha so child processes use the same. Returns
    the sha (or "worktree")."""
    got = pinned_solver_tree(commit)
    if got is None:
        os.environ["VALIDATION_SOLVER"] = "worktree"
        return "worktree"
    tree, sha = got
    if "yade_fe2" in sys.modules and not sys.modules["yade_fe2"].__file__.startswith(tree):
        raise RuntimeError(f"yade_fe2 already imported from {sys.modules['yade_fe2'].__file__}, not {tree}")
    if tree not in sys.path:
        sys.path.insert(0, tree)
    os.environ["VALIDATION_SOLVER"] = sha
    return sha


def fe2_builds_text(outs):
    """``"GEM build X"`` if every run folder in ``outs`` ({label: folder}) was made by build X,
    else the builds run by run (:func:`fe2_builds`)."""
    builds = {label: fe2_builds(out) for label, out in outs.items()}
    if len(set(builds.values())) == 1:
        return f"GEM build {next(iter(builds.values()))}"
    return "GEM builds " + "; ".join(f"{label}: {b}" for label, b in builds.items())


def _curve_steps(out):
    """The last step in ``out/curve.csv`` (written with every checkpoint), or -1 if none."""
    from yade_fe2.curves import read_curve

    path = os.path.join(out, "curve.csv")
    if not os.path.exists(path):
        return -1
    steps = read_curve(path)["step"]
    return int(steps[-1]) if len(steps) else -1


def fe2_biaxial_run(out, factory, **kw):
    """One resumable FE² biaxial run (``yade_fe2.fe2.run_biaxial(out, factory=factory, **kw)``)
    for the FE² studies: :func:`fe2_case_run` of ``run_biaxial``."""
    from yade_fe2.fe2 import run_biaxial

    return fe2_case_run(out, factory, run_biaxial, **kw)


def fe2_case_run(out, factory, run, retry=None, **kw):
    """One resumable run of a ready FE² case (``run(out, factory=factory, **kw)``: ``run_biaxial``,
    ``run_footing``). A run that stops with ``ConvergenceError`` stays stopped: the error is
    kept in ``out/failed.json`` and its converged rows are used; unless ``retry`` gives budgets
    of the macro solver (``{"max_cutbacks": 8, ...}``, of
    :data:`yade_fe2.fe2.solver.RESUME_BUDGETS`) it has not been retried with: then it resumes
    with them from its last checkpoint. Each retry is kept in ``out/retries.json`` (see
    :func:`fe2_retries`) and a retried run goes on with the last one's budgets. The GEM build
    that made each stretch of steps is appended to ``out/builds.json`` (see :func:`fe2_builds`).
    Returns ``(curve, failure)``."""
    from yade_fe2.curves import read_curve
    from yade_fe2.errors import ConvergenceError

    failed = os.path.join(out, "failed.json")
    retries_path = os.path.join(out, "retries.json")
    stopped = read_json(failed)
    retries = read_json(retries_path, [])
    if stopped is not None and retry and dict(retry) not in [r["budgets"] for r in retries]:
        retries.append({"budgets": dict(retry), "failure_before": stopped["failure"],
                        "step_before": _curve_steps(out), "date": time.strftime("%Y-%m-%d %H:%M %Z")})
        write_json_atomic(retries, retries_path)
        os.remove(failed)
        stopped = None
    if retries:
        kw = dict(kw, **retries[-1]["budgets"])
    if stopped is not None:
        return read_curve(os.path.join(out, "curve.csv")), stopped["failure"]
    failure = None
    first = _curve_steps(out)
    try:
        run(out, factory=factory, resume=True,
            progress=lambda k, n, rec: log(f"  step {k}/{n}: {rec['iterations']} Newton iterations"), **kw)
    except ConvergenceError as exc:
        failure = str(exc)
        log(f"  stopped: {failure}")
        write_json({"failure": failure}, failed)
    finally:
        last = _curve_steps(out)
        if last > first:
            builds = read_json(os.path.join(out, "builds.json"), [])
            builds.append({"build": solver_key(), "macro": macro_key(), "steps": [max(first, 0), last],
                           "date": time.strftime("%Y-%m-%d %H:%M %Z")})
            write_json_atomic(builds, os.path.join(out, "builds.json"))
    return read_curve(os.path.join(out, "curve.csv")), failure


def fe2_retries(out):
    """The retries of the stopped FE² run in ``out`` with other budgets (:func:`fe2_case_run`), as
    text: ``"stopped after step 36, resumed with max_cutbacks=8, last_follow_iter=200"``, or ''."""
    retries = read_json(os.path.join(out, "retries.json"), [])
    return "; ".join(f"stopped after step {r['step_before']}, resumed with "
                     + ", ".join(f"{k}={v}" for k, v in r["budgets"].items()) for r in retries)


def fe2_builds(out):
    """The GEM builds that made the steps of the FE² run in ``out``, as text: ``"9583308b65"``, or
    ``"fe27786b95 (steps 0-14), 9583308b65 (14-20)"``, each with its macro solver (:func:`macro_key`)
    where recorded: ``"d5cadb574f, macro solver 1f2e3d4c5b"``; ``"not recorded"`` for a run made
    before :func:`fe2_biaxial_run` kept ``builds.json``."""
    builds = read_json(os.path.join(out, "builds.json"))
    if not builds:
        return "not recorded"
    label = [b["build"] + (f", macro solver {b['macro']}" if b.get("macro") else "") for b in builds]
    if len(set(label)) == 1:
        return label[0]
    return ", ".join(f"{name} ({b['steps'][0]}-{b['steps'][1]})" for name, b in zip(label, builds))


def fe2_followed_steps(out):
    """(Sub-)steps of the FE² run in ``out`` (to its last checkpoint) that converged with the cells
    following the Newton iterates (:class:`yade_fe2.fe2.solver.Solver`), and how many of them
    followed at the smallest sub-step, from up to ``last_follow_tol``: ``(all, last)``."""
    from yade_fe2.fe2.checkpoint import load_checkpoint

    s = load_checkpoint(os.path.join(out, "checkpoint.pkl"))["solver"]
    return int(s.get("followed_steps", 0)), int(s.get("last_followed_steps", 0))


def fe2_collapses(out):
    """Collapsed cells of the FE² run in ``out`` (to its last checkpoint) that the points followed
    at the smallest sub-step (:class:`yade_fe2.fe2.solver.Solver`, ``collapse_jump``):
    ``{"steps": sub-steps followed for a collapse, "points": the Gauss points}``; runs made
    before the rule count none."""
    from yade_fe2.fe2.checkpoint import load_checkpoint

    s = load_checkpoint(os.path.join(out, "checkpoint.pkl"))["solver"]
    points = {int(k) for r in s["records"] for k in r.get("collapsed_points", ())} | set(s.get("step_collapsed", ()))
    return {"steps": int(s.get("collapse_steps", 0)), "points": sorted(points)}


def fe2_collapses_cell(collapses):
    """A table cell for :func:`fe2_collapses`'s result."""
    if not collapses["steps"]:
        return "none"
    return f"{collapses['steps']} (point{'s' if len(collapses['points']) > 1 else ''} {', '.join(map(str, collapses['points']))})"


def fe2_cells_apart(out, curve):
    """Gauss points of the FE² run in ``out`` whose cells came apart (a zero committed tangent,
    :func:`yade_fe2.fe2.solver.no_stiffness`), from the tangents in its ``results.h5`` (so runs
    made before the solver reported them count too), or None without that file:
    ``{"max": most points at a step, "steps": steps with any, "first_axial_strain": None or ε_y}``."""
    import h5py

    from yade_fe2.fe2.solver import no_stiffness

    path = os.path.join(out, "results.h5")
    if not os.path.exists(path):
        return None
    with h5py.File(path, "r") as f:
        counts = {int(k): int(no_stiffness(f["steps"][k]["tangent"][()]).sum()) for k in f["steps"]}
    hit = sorted(k for k, n in counts.items() if n)
    return {"max": max(counts.values(), default=0), "steps": len(hit),
            "first_axial_strain": _axial_strain_at(curve, hit[0]) if hit else None}


def _axial_strain_at(curve, step):
    """The axial strain ``-eyy`` of the curve's row for ``step``."""
    return float(-curve["eyy"][int(np.flatnonzero(np.asarray(curve["step"]) == step)[0])])


def fe2_cells_apart_cell(apart):
    """A table cell for :func:`fe2_cells_apart`'s result."""
    if apart is None:
        return "not stored"
    if not apart["steps"]:
        return "none"
    return f"{apart['max']} ({apart['steps']} steps, first at {100 * apart['first_axial_strain']:.2f} %)"


def fe2_localization(out, curve):
    """Loss of ellipticity in the FE² run in ``out`` (its ``localization.csv``, see
    :class:`yade_fe2.fe2.output.LocalizationLog`), or None if the run has no log (made before
    it existed): ``{"step", "axial_strain", "band_angle", "max_lost_fraction", "end_lost_fraction"}``,
    the first three None if no point ever lost it."""
    import csv

    path = os.path.join(out, "localization.csv")
    if not os.path.exists(path):
        return None
    with open(path, newline="") as f:
        rows = [{k: float(v) for k, v in r.items()} for r in csv.DictReader(f)]
    if not rows:
        return None
    first = next((r for r in rows if r["lost_fraction"] > 0), None)
    res = {"step": None, "axial_strain": None, "band_angle": None,
           "max_lost_fraction": max(r["lost_fraction"] for r in rows), "end_lost_fraction": rows[-1]["lost_fraction"]}
    if first is not None:
        res.update({"step": int(first["step"]), "axial_strain": _axial_strain_at(curve, first["step"]),
                    "band_angle": first["mean_band_angle_lost"]})
    return res


def fe2_localization_cell(loc):
    """A table cell for :func:`fe2_localization`'s result."""
    if loc is None:
        return "not logged"
    if loc["step"] is None:
        return "never"
    return (f"{100 * loc['axial_strain']:.2f} ({loc['band_angle']:.0f}°; max {100 * loc['max_lost_fraction']:.0f} %, "
            f"end {100 * loc['end_lost_fraction']:.0f} %)")


def plot_fe2_curves(curves, path):
    """Deviator and volumetric strain against axial strain of FE² curves ``{label: curve}``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a1, a2) = plt.subplots(2, 1, figsize=(6, 7), sharex=True)
    for label, c in curves.items():
        a1.plot(-100 * c["eyy"], c["q"] / 1e6, label=label)
        a2.plot(-100 * c["eyy"], 100 * c["ev"])
    a1.set_ylabel("deviator q [MPa]")
    a2.set_ylabel("ε_v = 1 − V/V0 [%] (contraction +)")
    a2.set_xlabel("axial strain ε_y [%]")
    a1.legend()
    for a in (a1, a2):
        a.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)

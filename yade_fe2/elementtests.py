"""Element tests of one periodic cell solved by GEM (quasi-static, :mod:`yade_fe2.gem`).

- :func:`biaxial`: drained biaxial compression, ``ε_yy`` driven compressive, ``σ_xx`` held at
  ``-σ3`` and ``σ_xy`` at 0 (mixed control of :meth:`GemCell.step`), from the isotropic state σ3.
- :func:`consolidate`: isotropic consolidation (every stress component driven) to a pressure.
- :func:`shear`: simple shear, ``γ_xy`` driven with ``ε_xx = 0`` and either ``ε_yy = 0``
  (constant volume) or ``σ_yy`` held at ``-normal_stress``.
- :func:`undrained`: undrained (constant-volume) biaxial compression, ``ε_yy`` driven
  compressive with the cell's area held and ``γ_xy = 0``, from the isotropic state p0: the
  effective stress path of an undrained test (dry grains; incompressible grains and water).
- :func:`cyclic`: the same constant-volume control with ``ε_yy`` cycled, or ``γ_xy`` (cyclic simple
  shear; strain-controlled cyclic undrained tests): shear modulus, damping and pore pressure
  cycle by cycle, cyclic liquefaction.
- :func:`cyclic_stress`: the same at a fixed cyclic stress ratio (stress-controlled, the driven
  strain of every step solved for its shear stress): cycles to liquefaction.

Every test writes its curve with the columns of :data:`yade_fe2.curves.COLUMNS` (the same as
:func:`yade_fe2.dem.biaxial`, so the curves overlay), a PNG plot and a JSON summary into the
folder ``out``, and returns ``{"curve", "summary", "steps", "files", "gem"}``: ``steps`` is the
per-step solver log (iterations, pseudo-transient iterations among them, substeps, candidate refreshes,
wall time of the step), ``gem`` the final :class:`~yade_fe2.gem.GemCell`.

Rows: row 0 is the converged start of the test (after the consolidation to σ3 that precedes a
biaxial or shear test, which is not part of the curve); strains are relative to it; ``ev`` is
``1 - A/A0`` of the cell area; ``iterations`` and ``residual`` are the Newton iterations and the
final relative unbalanced force of the step; ``wall_time`` the time since the test started
(accumulated over resumed runs). Only converged states are written.

Strain schedule: the first steps are small (``initial_steps`` steps up to ``fit_strain``, the
window of the initial modulus fit of :func:`yade_fe2.curves.biaxial_summary`), the rest uniform,
so that the initial Young's modulus and Poisson's ratio come from the curve as for DEM. The
summary also gives them from the exact condensed tangent of the initial state
(``young_tangent``, ``poisson_tangent``): the purely elastic response with every contact
sticking, an upper bound of the fitted secant values.

Localization: every step's converged tangent is tested for loss of ellipticity
(:func:`yade_fe2.localization.ellipticity`; per step ``ellipticity`` and ``band_angle`` in
``steps``). The summary gives ``min_ellipticity``, ``ellipticity_lost_step`` (the first step whose
tangent admits a shear band, or None), its ``ellipticity_lost_gamma_max`` and band angle
``band_angle_at_loss`` [deg, to the x axis], and for a biaxial test
``ellipticity_lost_axial_strain``.

Checkpoints: with ``out`` given, the :class:`GemCell` (pickled: bitwise-exact continuation) and
the curve so far are written atomically to ``<out>/gem_<test>.ckpt`` (temporary file, fsync,
:func:`os.replace`) after a step once :data:`CHECKPOINT_INTERVAL` has passed since the last
checkpoint, after the last step, and when the test stops early (a step that does not converge,
an exception from ``progress``, Ctrl-C between steps); ``resume=True`` rewrites the CSV from the
checkpoint and continues, giving the same rows as an uninterrupted run (wall times aside). A
killed run loses at most the steps of that interval. A step that does not
converge stops the test: the CSV, PNG and checkpoint hold the converged steps and
:class:`~yade_fe2.errors.ConvergenceError` is raised saying at which step and strain; its
``result`` attribute is the partial result.
"""
from __future__ import annotations

import copy
import hashlib
import json
import math
import os
import pickle
import time

import numpy as np

from . import curves, structure
from .cell import Cell
from .errors import ConvergenceError, InputError
from .gem import GemCell, SolverOptions
from .localization import ellipticity

__all__ = ["biaxial", "undrained", "cyclic", "consolidate", "shear", "strain_schedule", "drained_tangent",
           "plot_undrained", "plot_cyclic", "write_cycles", "CYCLE_COLUMNS",
           "CHECKPOINT_VERSION"]

#: Version of the checkpoint layout; a checkpoint of another version is refused.
CHECKPOINT_VERSION = 1
#: Seconds of steps between two checkpoints of a test (each costs a pickle and an fsync: 3.6 ms
#: per step of a 200-grain test when written after every step, 0.36 s of its 2.5 s of solves).
CHECKPOINT_INTERVAL = 1.0
#: A consolidation step changes the pressure by at most this factor.
CONSOLIDATION_RATIO = 1.25


# -- helpers --------------------------------------------------------------------------------------
def strain_schedule(total, steps, initial_steps=5, fit_strain=2.5e-4):
    """Cumulative strains ``(steps + 1,)`` from 0 to ``total`` at which a test's steps end.

    ``n1 = min(initial_steps, steps // 2)`` equal steps up to ``e1 = min(fit_strain, total n1/steps)``
    (just inside the initial-modulus window), then equal steps to ``total``.
    """
    n1 = min(int(initial_steps), steps // 2)
    e1 = min(fit_strain * (1.0 - 1e-6), total * n1 / steps) if n1 else 0.0
    first = np.linspace(0.0, e1, n1 + 1)
    rest = np.linspace(e1, total, steps - n1 + 1)[1:]
    out = np.concatenate([first, rest])
    out[-1] = total
    return out


def drained_tangent(C, driven, held):
    """Response to a unit increment of strain component ``driven`` with the stress components
    ``held`` (indices) constant and the others' strains zero, from a Voigt tangent ``C``.

    Returns ``(dstrain (3,), dstress (3,))``.
    """
    C = np.asarray(C, float)
    held = list(held)
    de = np.zeros(3)
    de[driven] = 1.0
    if held:
        A = C[np.ix_(held, held)]
        de[held] = np.linalg.solve(A, -C[held, driven])
    return de, C @ de


def _fingerprint(cell):
    h = hashlib.sha1()
    for a in (cell.hsize, cell.centres, cell.radii, cell.rotations, cell.contacts.fn, cell.contacts.ft,
              cell.contacts.i, cell.contacts.j, cell.strain):
        h.update(np.ascontiguousarray(a).tobytes())
    h.update(json.dumps([cell.material.kn, cell.material.kt, cell.material.friction_deg,
                         cell.material.cohesion, cell.material.thickness]).encode())
    return h.hexdigest()


def _options_dict(options):
    return {k: getattr(options, k) for k in ("tol", "max_iter", "max_cuts", "margin", "regularization")}


def _check_steps(steps, what="steps"):
    if isinstance(steps, bool) or not isinstance(steps, (int, np.integer)) or steps < 1:
        raise InputError(f"{what} must be a positive integer, got {steps!r}")


def _check_cell(cell):
    if not isinstance(cell, Cell):
        raise InputError(f"cell must be a yade_fe2.cell.Cell, got {type(cell).__name__}")
    if cell.n_grains == 0 or len(cell.contacts) == 0:
        raise InputError("the cell has no contacts: pack it first (yade-fe2 pack)")


def _check_positive(name, value, unit="Pa"):
    if value is None:
        return
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating)) or not (
            math.isfinite(value) and value > 0):
        raise InputError(f"{name} must be a positive number [{unit}] (compression positive), got {value!r}")


def _atomic_pickle(obj, path):
    tmp = f"{path}.tmp"
    with open(tmp, "wb") as f:
        pickle.dump(obj, f, protocol=pickle.HIGHEST_PROTOCOL)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def _atomic_csv(rows, path):
    tmp = f"{path}.tmp"
    w = curves.CurveWriter(tmp)
    try:
        for r in rows:
            w.write(r)
    finally:
        w.close()
    os.replace(tmp, path)


def _row(k, gem, cell, strain0, area0, result, wall):
    strain = gem.strain - strain0
    stress = gem.stress
    row = {"step": k, "exx": strain[0], "eyy": strain[1], "gxy": strain[2],
           "sxx": stress[0], "syy": stress[1], "sxy": stress[2]}
    row.update(curves.derived(strain, stress, cell.area / area0))
    row.update({
        "coordination": structure.coordination(cell),
        "sliding_fraction": structure.sliding_fraction(cell),
        "void_ratio": structure.void_ratio(cell),
        "iterations": result.iterations if result is not None else 0,
        "residual": result.residual if result is not None else 0.0,
        "wall_time": wall,
    })
    return {n: (int(row[n]) if n == "step" else float(row[n])) for n in curves.NAMES}


def _log(result, dt):
    ell = ellipticity(result.tangent)
    return {"iterations": int(result.iterations), "damped_iterations": int(result.damped_iterations),
            "relaxation_steps": int(result.relaxation_steps),
            "dissipative_steps": int(result.dissipative_steps),
            "substeps": int(result.substeps), "refreshes": int(result.refreshes),
            "residual": float(result.residual), "n_contacts": int(result.n_contacts),
            "n_sliding": int(result.n_sliding), "time": float(dt),
            "ellipticity": float(ell.indicator), "band_angle": float(ell.band_angle)}


def _first_loss(st):
    """Index into ``st["log"]`` of the first step whose tangent lost ellipticity, or None."""
    return next((i for i, l in enumerate(st["log"]) if l.get("ellipticity", 1.0) <= 0), None)


def _localization_summary(st):
    log = st["log"]
    values = [l["ellipticity"] for l in log if "ellipticity" in l]
    i = _first_loss(st)
    return {"min_ellipticity": float(min(values)) if values else math.nan,
            "ellipticity_lost_step": None if i is None else i + 1,
            "ellipticity_lost_gamma_max": None if i is None else float(st["rows"][i + 1]["gamma_max"]),
            "band_angle_at_loss": None if i is None else float(log[i]["band_angle"])}


def _consolidation(gem, target, n_steps, what):
    """Stress-driven steps (every component) from the committed stress to ``target``; returns the
    step logs."""
    start = gem.stress
    target = np.asarray(target, float)
    if n_steps is None:
        p0 = max(-0.5 * (start[0] + start[1]), 1e-300)
        p1 = max(-0.5 * (target[0] + target[1]), 1e-300)
        n_steps = max(1, math.ceil(abs(math.log(p1 / p0)) / math.log(CONSOLIDATION_RATIO) - 1e-9))
    logs = []
    for k in range(1, n_steps + 1):
        t0 = time.perf_counter()
        goal = start + (target - start) * (k / n_steps)
        try:
            r = gem.step(np.zeros(3), (True, True, True), goal)
        except ConvergenceError as exc:
            raise ConvergenceError(
                f"GEM {what}: consolidation step {k} of {n_steps} (to p = {-0.5 * (goal[0] + goal[1]):.6g} Pa) "
                f"did not converge: {exc}", residual=exc.residual, state=exc.state) from exc
        logs.append(_log(r, time.perf_counter() - t0))
    return logs


# -- the generic stepping loop --------------------------------------------------------------------
class _Test:
    """Runs the steps of one element test with checkpoints; subclasses define the control."""

    name = ""
    strain_label = ""

    def __init__(self, cell, options, out, progress, resume, params):
        _check_cell(cell)
        if options is None:
            options = SolverOptions()
        elif isinstance(options, dict):
            options = SolverOptions(**options)
        if not isinstance(options, SolverOptions):
            raise InputError("options must be a yade_fe2.gem.SolverOptions (or a dict of its fields)")
        if resume and not out:
            raise InputError("resume=True needs the output folder 'out' of the stopped run")
        self.cell, self.options, self.out, self.progress = cell, options, out, progress
        self.params = dict(params, test=self.name, options=_options_dict(options), cell=_fingerprint(cell))
        self.files = {}
        if out:
            try:
                os.makedirs(out, exist_ok=True)
            except OSError as exc:
                raise InputError(f"cannot create the output folder {out!r}: {exc}") from exc
            base = os.path.join(out, f"gem_{self.name}")
            self.files = {"csv": base + ".csv", "png": base + ".png", "json": base + ".json",
                          "checkpoint": base + ".ckpt"}
        self.resume = resume

    # subclass interface
    def prepare(self, gem):
        """Bring the fresh GemCell to the start of the test; returns the step logs."""
        return []

    def control(self, k, st):
        """``(de, mask, target)`` of step k (1-based) given the run state ``st``."""
        raise NotImplementedError

    def describe(self, k):
        """Where step k goes, for error messages."""
        raise NotImplementedError

    def summarize(self, curve, st):
        raise NotImplementedError

    def plot(self, curve, path):
        raise NotImplementedError

    def after_step(self, k, result, st):
        pass

    def advance(self, gem, k, st):
        """Solve and commit step k (:meth:`control`'s increment); returns its StepResult, or
        None where the test ends before the step (``st["done"]`` set, nothing committed), and
        the GemCell the test goes on with (``gem``, or one that replaces it)."""
        de, mask, target = self.control(k, st)
        return gem.step(de, mask, target), gem

    # ---------------------------------------------------------------------------------------
    def _start(self):
        t0 = time.perf_counter()
        gem = GemCell(self.cell, self.options)
        prep = self.prepare(gem)
        cell = gem.cell()
        st = {"k": 0, "rows": [], "log": [], "prep": prep, "strain0": gem.strain, "area0": cell.area,
              "initial_stress": gem.stress, "prev_de": None, "wall": 0.0, "done": False}
        st["initial"] = self.initial_figures(gem)
        st["wall"] = time.perf_counter() - t0
        row = _row(0, gem, cell, st["strain0"], st["area0"], None, st["wall"])
        row["iterations"] = sum(p["iterations"] for p in prep)
        row["residual"] = prep[-1]["residual"] if prep else 0.0
        st["rows"].append(row)
        return gem, st

    def initial_figures(self, gem):
        return {}

    def _checkpoint(self, gem, st):
        if self.files:
            _atomic_pickle({"version": CHECKPOINT_VERSION, "params": self.params, "gem": gem, "state": st},
                           self.files["checkpoint"])

    def _load(self):
        path = self.files["checkpoint"]
        if not os.path.exists(path):
            return None
        try:
            with open(path, "rb") as f:
                ck = pickle.load(f)
        except Exception as exc:
            raise InputError(f"cannot read the checkpoint {path!r}: {exc}; delete it to start afresh") from exc
        if not isinstance(ck, dict) or ck.get("version") != CHECKPOINT_VERSION:
            raise InputError(f"{path!r} is not a checkpoint of this version of yade-fe2; delete it to start afresh")
        if ck["params"] != self.params:
            diff = sorted(k for k in set(ck["params"]) | set(self.params)
                          if ck["params"].get(k) != self.params.get(k))
            raise InputError(
                f"the checkpoint {path!r} belongs to another run (different {', '.join(diff)}): resume with the "
                "same cell and parameters, or run without resume to start afresh")
        return ck["gem"], ck["state"]

    def run(self):
        loaded = self._load() if self.resume else None
        resumed = loaded is not None
        if resumed:
            gem, st = loaded
        else:
            gem, st = self._start()
            self._checkpoint(gem, st)
        if self.files:
            _atomic_csv(st["rows"], self.files["csv"])
        writer = curves.CurveWriter(self.files["csv"], append=True) if self.files else None
        if self.progress and not resumed:
            self.progress(dict(st["rows"][0], total_steps=self.steps, damped_iterations=0, relaxation_steps=0,
                               dissipative_steps=0,
                               substeps=0, refreshes=0, step_time=st["wall"]))
        error = None
        saved_k, saved_at = st["k"], time.perf_counter()
        settled = True  # gem and st are the same committed step (a checkpoint may be written)
        try:
            while st["k"] < self.steps and not st["done"]:
                k = st["k"] + 1
                t0 = time.perf_counter()
                settled = False
                try:
                    result, gem = self.advance(gem, k, st)
                except ConvergenceError as exc:
                    settled = True  # the step was not committed
                    st["wall"] += time.perf_counter() - t0
                    where = self.describe(k)
                    error = ConvergenceError(
                        f"GEM {self.name} test stopped at step {k} of {self.steps} ({where}): {exc}. "
                        f"The {st['k'] + 1} converged rows are kept"
                        + (f" in {self.files['csv']}; the checkpoint {self.files['checkpoint']} resumes "
                           f"from step {st['k']}" if self.files else ""),
                        residual=exc.residual, state=exc.state)
                    error.step, error.where = k, where
                    error.__cause__ = exc
                    break
                dt = time.perf_counter() - t0
                st["wall"] += dt
                if result is None:
                    settled = True
                    break
                st["prev_de"] = result.strain_increment.copy()
                cell = gem.cell()
                row = _row(k, gem, cell, st["strain0"], st["area0"], result, st["wall"])
                st["rows"].append(row)
                log = _log(result, dt)
                st["log"].append(log)
                st["k"] = k
                self.after_step(k, result, st)
                settled = True
                if time.perf_counter() - saved_at >= CHECKPOINT_INTERVAL:
                    self._checkpoint(gem, st)
                    saved_k, saved_at = k, time.perf_counter()
                if writer:
                    writer.write(row)
                if self.progress:
                    self.progress(dict(row, total_steps=self.steps, damped_iterations=log["damped_iterations"],
                                       relaxation_steps=log["relaxation_steps"],
                                       dissipative_steps=log["dissipative_steps"], substeps=log["substeps"],
                                       refreshes=log["refreshes"], step_time=dt))
        finally:
            if settled and saved_k != st["k"]:  # after the last step, or where the test stopped
                self._checkpoint(gem, st)
            if writer:
                writer.close()
        out = self._finish(gem, st, resumed, error)
        if error is not None:
            error.result = out
            raise error
        return out

    def _finish(self, gem, st, resumed, error):
        curve = {n: np.array([r[n] for r in st["rows"]], float) for n in curves.NAMES}
        summary = self.summarize(curve, st) if len(st["rows"]) >= 2 else {}
        log = st["log"]
        it = np.array([l["iterations"] for l in log], int)
        damped = np.array([l["damped_iterations"] for l in log], int)
        times = np.array([l["time"] for l in log], float)
        summary.update(st["initial"])
        summary.update(_localization_summary(st))
        summary.update({
            "test": self.name, "n_grains": int(gem.n_grains), "tol": self.options.tol,
            "steps": int(self.steps), "steps_done": int(st["k"]), "completed": error is None,
            "wall_time": float(st["wall"]),
            "iterations": int(it.sum()), "damped_iterations": int(damped.sum()),
            # logs of runs begun before the relaxation existed have no count: none were taken
            "relaxation_steps": int(sum(l.get("relaxation_steps", 0) for l in log)),
            # steps that settled a collapse by the dissipative relaxation, and its steps
            "collapse_steps": int(sum(1 for l in log if l.get("dissipative_steps", 0))),
            "dissipative_steps": int(sum(l.get("dissipative_steps", 0) for l in log)),
            "iterations_per_step": float(it.mean()) if len(it) else 0.0,
            "max_iterations": int(it.max()) if len(it) else 0,
            "damped_steps": int(np.count_nonzero(damped)),
            "substeps": int(sum(l["substeps"] for l in log)),
            "refreshes": int(sum(l["refreshes"] for l in log)),
            "max_residual": float(max((l["residual"] for l in log), default=0.0)),
            "time_per_step": float(times.mean()) if len(times) else 0.0,
            "max_step_time": float(times.max()) if len(times) else 0.0,
            "preparation_steps": len(st["prep"]),
            "preparation_iterations": int(sum(p["iterations"] for p in st["prep"])),
            "resumed": bool(resumed),
        })
        if error is not None:
            summary["failed_step"] = int(error.step)
            summary["failure"] = str(error)
        if self.files:
            if len(st["rows"]) >= 2:
                self.plot(curve, self.files["png"])
            else:
                self.files.pop("png")
            summary.update({k: os.path.abspath(v) for k, v in self.files.items()})
            with open(self.files["json"], "w") as f:
                json.dump(summary, f, indent=1, default=float)
        return {"curve": curve, "summary": summary, "steps": log, "files": dict(self.files), "gem": gem}


def _plot_two(x, y1, y2, xlabel, y1label, y2label, path, title):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(6, 7), sharex=True)
    ax1.plot(x, y1, ".-", lw=1.2, ms=3)
    ax1.set_ylabel(y1label)
    ax1.grid(alpha=0.3)
    ax2.plot(x, y2, ".-", lw=1.2, ms=3, color="C1")
    ax2.set_ylabel(y2label)
    ax2.set_xlabel(xlabel)
    ax2.grid(alpha=0.3)
    ax1.set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


# -- biaxial ----------------------------------------------------------------------------------------
class _Compression(_Test):
    """The tests that drive ``ε_yy`` compressive along :func:`strain_schedule` from the isotropic
    state ``p`` (the consolidation before them): :class:`_Biaxial` and :class:`_Undrained`.
    ``pressure_key`` names ``p`` among the parameters."""

    pressure_key = ""

    def __init__(self, cell, axial_strain, steps, pressure, options, out, progress, resume, initial_steps,
                 fit_strain):
        _check_cell(cell)
        if isinstance(axial_strain, bool) or not isinstance(axial_strain, (int, float, np.floating)) or not (
                math.isfinite(axial_strain) and 0 < axial_strain <= 0.5):
            raise InputError(f"axial_strain must be in (0, 0.5] (compressive, e.g. 0.1), got {axial_strain!r}")
        _check_steps(steps)
        _check_positive(self.pressure_key, pressure)
        self.p = float(self.default_pressure(cell) if pressure is None else pressure)
        self.steps = int(steps)
        self.fit_strain = float(fit_strain)
        self.schedule = strain_schedule(float(axial_strain), self.steps, initial_steps, fit_strain)
        super().__init__(cell, options, out, progress, resume,
                         {"axial_strain": float(axial_strain), "steps": self.steps, self.pressure_key: self.p,
                          "initial_steps": int(initial_steps), "fit_strain": self.fit_strain})

    def default_pressure(self, cell):
        raise NotImplementedError

    def prepare(self, gem):
        return _consolidation(gem, [-self.p, -self.p, 0.0], None, f"{self.name} test")


class _Biaxial(_Compression):
    name = "biaxial"
    pressure_key = "lateral_stress"

    def default_pressure(self, cell):
        s3 = -float(structure.love_stress(cell)[0])
        if not s3 > 0:
            raise InputError("the cell is not in compression (σ_xx >= 0): give lateral_stress explicitly")
        return s3

    def initial_figures(self, gem):
        C = gem.copy().trial(np.zeros(3)).tangent
        de, ds = drained_tangent(C, 1, [0, 2])
        e2, nu2 = ds[1], -de[0]
        nu = nu2 / (1.0 + nu2)
        return {"young_tangent": float(e2 * (1.0 - nu**2)), "poisson_tangent": float(nu),
                "initial_tangent": C.tolist()}

    def control(self, k, st):
        deyy = -(self.schedule[k] - self.schedule[k - 1])
        prev = st["prev_de"]
        dexx = 0.0 if prev is None or prev[1] == 0 else prev[0] * deyy / prev[1]
        return np.array([dexx, deyy, 0.0]), (True, False, True), np.array([-self.p, 0.0, 0.0])

    def describe(self, k):
        return (f"axial strain {100 * self.schedule[k - 1]:.4g} % -> {100 * self.schedule[k]:.4g} %, "
                f"σ3 = {self.p:.6g} Pa")

    def summarize(self, curve, st):
        s = curves.biaxial_summary(curve, fit_strain=self.fit_strain)
        s.update({
            "lateral_stress": self.p,
            "axial_strain": float(self.schedule[-1]),
            "axial_strain_reached": float(-curve["eyy"][-1]),
            "max_lateral_error": float(np.max(np.abs(curve["sxx"] + self.p)) / self.p),
            "max_shear_error": float(np.max(np.abs(curve["sxy"])) / self.p),
        })
        i = _first_loss(st)
        s["ellipticity_lost_axial_strain"] = None if i is None else float(-curve["eyy"][i + 1])
        return s

    def plot(self, curve, path):
        _plot_two(-100.0 * curve["eyy"], curve["stress_ratio"], 100.0 * curve["ev"], "axial strain -εyy [%]",
                  "stress ratio σ1/σ3", "volumetric strain εv = 1 - A/A0 [%]", path,
                  f"GEM drained biaxial, {self.cell.n_grains} grains, σ3 = {self.p / 1e6:.4g} MPa")


def biaxial(cell, axial_strain=0.1, steps=100, lateral_stress=None, options=None, out=None, progress=None,
            resume=False, *, initial_steps=5, fit_strain=2.5e-4):
    """Drained biaxial test of ``cell`` by GEM.

    The cell is first consolidated isotropically to ``σ = (-σ3, -σ3, 0)`` (stress-controlled GEM
    steps, not part of the curve); then ``ε_yy`` is driven compressive in ``steps`` steps (see
    :func:`strain_schedule`) with ``σ_xx = -σ3`` and ``σ_xy = 0`` held.

    Parameters
    ----------
    cell : Cell
        A packed cell (e.g. :func:`yade_fe2.packing.pack_cell`); not modified.
    axial_strain : float
        Final compressive axial strain ``-ε_yy``, in (0, 0.5].
    steps : int
        Number of GEM steps (>= 1).
    lateral_stress : float, optional
        σ3 [Pa], compression positive; default the cell's ``-σ_xx``.
    options : SolverOptions or dict, optional
    out : str, optional
        Output folder: ``gem_biaxial.csv``, ``.png``, ``.json`` and the checkpoint ``.ckpt``.
    progress : callable, optional
        Called with each row dict (plus ``total_steps``, ``damped_iterations``,
        ``relaxation_steps``, ``dissipative_steps``, ``substeps``, ``refreshes``, ``step_time``).
    resume : bool
        Continue from the checkpoint in ``out`` (a fresh start if there is none).
    initial_steps, fit_strain :
        Small steps at the start and the strain window of the initial modulus fit.

    Returns
    -------
    dict
        ``curve``, ``summary`` (:func:`yade_fe2.curves.biaxial_summary` figures: ``young``,
        ``poisson``, ``peak_stress_ratio``, ``peak_friction_deg``, ... plus ``young_tangent``,
        ``poisson_tangent`` from the initial tangent, ``max_lateral_error``, ``wall_time``,
        ``iterations``, ``damped_iterations``, ...), ``steps`` (per-step log), ``files``, ``gem``.

    Raises
    ------
    InputError
        Invalid parameters, or a checkpoint of another run.
    ConvergenceError
        A step did not converge (attribute ``result``: the partial result).
    """
    return _Biaxial(cell, axial_strain, steps, lateral_stress, options, out, progress, resume,
                    initial_steps, fit_strain).run()


# -- undrained (constant-volume) biaxial ------------------------------------------------------------
class _ConstantVolume:
    """What the constant-volume tests (:class:`_Undrained`, :class:`_Cyclic`) share: ``p0``
    defaults to the cell's mean stress, the initial figure is the exact tangent's shear
    modulus, and a step of ``Δε_yy`` holds the cell's area exactly with ``γ_xy = 0``."""

    def default_pressure(self, cell):
        p = -0.5 * float(np.sum(structure.love_stress(cell)[:2]))
        if not p > 0:
            raise InputError("the cell is not in compression: give pressure explicitly")
        return p

    def initial_figures(self, gem):
        C = gem.copy().trial(np.zeros(3)).tangent
        ds = C @ np.array([1.0, -1.0, 0.0])  # unit pure shear, εxx - εyy = 2
        return {"shear_modulus_tangent": float((ds[0] - ds[1]) / 4.0), "initial_tangent": C.tolist()}

    @staticmethod
    def constant_volume(deyy):
        """The strain-driven step of ``deyy``: the area scales by ``(1 + Δε_xx)(1 + Δε_yy) = 1``."""
        return np.array([-deyy / (1.0 + deyy), deyy, 0.0]), (False, False, False), None


class _Undrained(_ConstantVolume, _Compression):
    name = "undrained"
    pressure_key = "pressure"

    def control(self, k, st):
        return self.constant_volume(-(self.schedule[k] - self.schedule[k - 1]))

    def describe(self, k):
        return (f"axial strain {100 * self.schedule[k - 1]:.4g} % -> {100 * self.schedule[k]:.4g} % at constant "
                f"volume, p0 = {self.p:.6g} Pa")

    def summarize(self, curve, st):
        s = curves.undrained_summary(curve, fit_strain=self.fit_strain)
        s.update({"pressure": self.p, "axial_strain": float(self.schedule[-1]),
                  "axial_strain_reached": float(-curve["eyy"][-1]),
                  "max_shear_stress": float(np.max(np.abs(curve["sxy"])) / self.p)})
        i = _first_loss(st)
        s["ellipticity_lost_axial_strain"] = None if i is None else float(-curve["eyy"][i + 1])
        return s

    def plot(self, curve, path):
        plot_undrained(curve, path, f"GEM undrained biaxial, {self.cell.n_grains} grains, "
                                    f"p0 = {self.p / 1e6:.4g} MPa")


def plot_undrained(curve, path, title):
    """PNG of an undrained biaxial curve (GEM's or DEM's): q against the axial strain, and the
    effective stress path q against p (MPa), with the curve's peak stress ratio
    (:func:`yade_fe2.curves.undrained_summary`) as a line through the origin."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 4.2))
    ax1.plot(-100.0 * curve["eyy"], curve["q"] / 1e6, ".-", lw=1.2, ms=3)
    ax1.set_xlabel("axial strain -εyy [%]")
    ax1.set_ylabel("deviator q = σ1 - σ3 [MPa]")
    ax1.grid(alpha=0.3)
    ax2.plot(curve["p"] / 1e6, curve["q"] / 1e6, ".-", lw=1.2, ms=3, color="C1")
    r = curves.undrained_summary(curve)["peak_stress_ratio"]
    m = 2.0 * (r - 1.0) / (r + 1.0)  # q / p at σ1/σ3 = r (2D: p = (σ1 + σ3)/2)
    pmax = float(np.max(curve["p"])) / 1e6
    ax2.plot([0.0, pmax], [0.0, m * pmax], "k--", lw=0.8, label=f"peak σ1/σ3 = {r:.3f}")
    ax2.set_xlabel("mean effective stress p [MPa]")
    ax2.set_ylabel("deviator q [MPa]")
    ax2.set_xlim(left=0.0)
    ax2.set_ylim(bottom=0.0)
    ax2.legend()
    ax2.grid(alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def undrained(cell, axial_strain=0.1, steps=100, pressure=None, options=None, out=None, progress=None,
              resume=False, *, initial_steps=5, fit_strain=2.5e-4):
    """Undrained (constant-volume) biaxial test of ``cell`` by GEM.

    The cell is first consolidated isotropically to ``σ = (-p0, -p0, 0)`` (not part of the
    curve); then ``ε_yy`` is driven compressive in ``steps`` steps (see :func:`strain_schedule`)
    with ``ε_xx`` such that the cell's area stays the same, exactly (each step's
    ``(1 + Δε_xx)(1 + Δε_yy) = 1``), and ``γ_xy = 0``. Every step is strain-driven: the mean
    stress p follows from the grains, contractive packings losing it (towards liquefaction) and
    dilative ones gaining it. For dry grains this is the effective stress path of the undrained
    test of the saturated soil with incompressible grains and water.

    Parameters
    ----------
    cell, axial_strain, steps, options, out, progress, resume, initial_steps, fit_strain :
        As :func:`biaxial` (the files are ``gem_undrained.*``).
    pressure : float, optional
        p0 [Pa], compression positive; default the cell's mean stress.

    Returns
    -------
    dict
        As :func:`biaxial`; the summary has the figures of :func:`yade_fe2.curves.undrained_summary`
        (``shear_modulus``, ``peak_q``, ``min_p``, ``peak_stress_ratio``, ...) plus
        ``shear_modulus_tangent`` (from the exact initial tangent) and ``max_shear_stress``
        (max ``|σxy|/p0``).
    """
    return _Undrained(cell, axial_strain, steps, pressure, options, out, progress, resume, initial_steps,
                      fit_strain).run()


# -- cyclic undrained (constant-volume) ------------------------------------------------------------
class _Cyclic(_ConstantVolume, _Test):
    """Strain-controlled: the driven strain on :func:`yade_fe2.curves.cyclic_path`."""

    name = "cyclic"
    amplitude_key = "amplitude"  # the name of ``amplitude`` in the parameters and the summary

    def __init__(self, cell, amplitude, cycles, steps_per_cycle, pressure, options, out, progress, resume,
                 stop_at_liquefaction, liquefied_ratio, shear, more_params=None):
        _check_cell(cell)
        curves.check_cyclic(amplitude, cycles, steps_per_cycle, liquefied_ratio, shear,
                            stress_ratio=self.amplitude_key == "stress_ratio")
        self.shear = shear
        self.driven = "axial strain εyy" if shear == "axial" else "shear strain γxy"
        _check_positive("pressure", pressure)
        self.p = float(self.default_pressure(cell) if pressure is None else pressure)
        self.amplitude, self.cycles, self.per = float(amplitude), int(cycles), int(steps_per_cycle)
        self.steps = self.cycles * self.per
        self.stop, self.liquefied_ratio = bool(stop_at_liquefaction), float(liquefied_ratio)
        self.path = curves.cyclic_path(self.amplitude, self.cycles, self.per, shear)
        super().__init__(cell, options, out, progress, resume,
                         dict({self.amplitude_key: self.amplitude, "cycles": self.cycles, "steps_per_cycle": self.per,
                               "pressure": self.p, "stop_at_liquefaction": self.stop,
                               "liquefied_ratio": self.liquefied_ratio, "shear": shear}, **(more_params or {})))
        if self.files:
            self.files["cycles_csv"] = os.path.join(out, f"gem_{self.name}_cycles.csv")

    def prepare(self, gem):
        return _consolidation(gem, [-self.p, -self.p, 0.0], None, "cyclic test")

    def initial_figures(self, gem):
        if self.shear == "axial":
            return super().initial_figures(gem)
        C = gem.copy().trial(np.zeros(3)).tangent
        return {"shear_modulus_tangent": float(C[2, 2]), "initial_tangent": C.tolist()}

    def control(self, k, st):
        return self._increment(self.path[k] - self.path[k - 1]), (False, False, False), None

    def _increment(self, s):
        """The constant-volume step of the driven strain s (``Δε_yy``, or ``Δγ_xy``: the cell's area
        scales by (1 + Δεxx)(1 + Δεyy) - Δγ²/4 in a step, held by Δεxx = Δεyy)."""
        if self.shear == "axial":
            return self.constant_volume(s)[0]
        a = math.sqrt(1.0 + 0.25 * s * s) - 1.0
        return np.array([a, a, s])

    def describe(self, k):
        return (f"cycle {(k - 1) // self.per + 1}, {self.driven} {100 * self.path[k - 1]:+.4g} % -> "
                f"{100 * self.path[k]:+.4g} % at constant volume, p0 = {self.p:.6g} Pa")

    def after_step(self, k, result, st):
        if self.stop and st["rows"][-1]["p"] <= self.liquefied_ratio * st["rows"][0]["p"]:
            st["done"] = True

    def summarize(self, curve, st):
        s = curves.cyclic_summary(curve, self.per, self.liquefied_ratio, self.shear)
        s.update({"pressure": self.p, self.amplitude_key: self.amplitude, "cycles_asked": self.cycles,
                  "steps_per_cycle": self.per, "shear": self.shear, "stopped_at_liquefaction": bool(st.get("done"))})
        if self.shear == "axial":
            s["max_shear_stress"] = float(np.max(np.abs(curve["sxy"])) / self.p)
        return s

    def plot(self, curve, path):
        plot_cyclic(curve, self.per, path, f"GEM cyclic undrained ({self.shear} shear), {self.cell.n_grains} grains, "
                                           f"p0 = {self.p / 1e6:.4g} MPa, ±{100 * self.amplitude:.3g} %", self.shear)

    def _finish(self, gem, st, resumed, error):
        out = super()._finish(gem, st, resumed, error)
        if self.files and out["summary"].get("cycles"):
            write_cycles(out["summary"]["cycles"], self.files["cycles_csv"])
        return out


class _Flow(Exception):
    """No driven strain increment up to the strain limit brings τ to its target; ``tau``: the
    trials' τ closest to it."""

    def __init__(self, tau):
        super().__init__(tau)
        self.tau = tau


class _CyclicStress(_Cyclic):
    """Stress-controlled: the shear stress τ on a triangular wave of ``stress_ratio × p0``
    (positive first), the driven strain of every step solved for it (:meth:`advance`)."""

    name = "cyclic_stress"
    amplitude_key = "stress_ratio"
    max_trials = 60
    max_cuts = 4

    def __init__(self, cell, stress_ratio, cycles, steps_per_cycle, pressure, options, out, progress, resume,
                 strain_limit, stop_at_liquefaction, liquefied_ratio, shear, stress_tol, snap_tol):
        for name, v, lo, hi in (("strain_limit", strain_limit, 0, 0.5), ("stress_tol", stress_tol, 0, 1e-2),
                                ("snap_tol", snap_tol, None, 0.1)):
            if isinstance(v, bool) or not isinstance(v, (int, float, np.floating)) or not (
                    math.isfinite(v) and (v >= 0 if lo is None else v > lo) and v <= hi):
                raise InputError(f"{name} must be in {'[0' if lo is None else '(0'}, {hi:g}], got {v!r}")
        self.strain_limit, self.stress_tol, self.snap_tol = float(strain_limit), float(stress_tol), float(snap_tol)
        super().__init__(cell, stress_ratio, cycles, steps_per_cycle, pressure, options, out, progress, resume,
                         stop_at_liquefaction, liquefied_ratio, shear,
                         {"strain_limit": self.strain_limit, "stress_tol": self.stress_tol, "snap_tol": self.snap_tol})
        self.path = curves.cyclic_path(self.amplitude * self.p, self.cycles, self.per, "simple")
        self.column = "eyy" if shear == "axial" else "gxy"

    # the derivative of the constant-volume increment (_increment) of a driven strain s, and τ
    def _dincrement(self, s):
        if self.shear == "axial":
            return np.array([-1.0 / (1.0 + s) ** 2, 1.0, 0.0])
        c = 0.25 * s / math.sqrt(1.0 + 0.25 * s * s)
        return np.array([c, c, 1.0])

    def _tau(self, stress):
        return 0.5 * (stress[0] - stress[1]) if self.shear == "axial" else stress[2]

    def _slope(self, tangent, s):
        d = np.asarray(tangent) @ self._dincrement(s)
        return float(0.5 * (d[0] - d[1]) if self.shear == "axial" else d[2])

    def describe(self, k):
        return (f"cycle {(k - 1) // self.per + 1}, shear stress τ {self.path[k - 1]:+.6g} Pa -> {self.path[k]:+.6g} Pa "
                f"at constant volume, p0 = {self.p:.6g} Pa")

    def advance(self, gem, k, st):
        """Step k: τ from ``path[k-1]`` to its target ``path[k]`` (:meth:`_solve`). Where a solve
        fails (τ jumps across the target: an instability within the step; or it does not get
        there) or flows, the step's change of τ is halved, up to ``max_cuts`` times, the
        sub-steps committed in turn: a flow is one also from a sub-step of 1/16 of the step (a
        single increment from the committed state, past the peak of τ, may land short of where
        smaller ones go). The step is worked on a copy of the cell, which the test goes on with
        once the step is done: where it flows (None) the test ends with the cell of step k - 1."""
        work = gem.copy()
        counts = dict.fromkeys(("iterations", "reused_iterations", "damped_iterations", "relaxation_steps",
                                "dissipative_steps", "refreshes"), 0)
        counts["substeps"], st["trials"] = 1, 0
        # what the sub-steps record goes with the step: kept where it is done, else put back
        before = {key: copy.deepcopy(st[key]) for key in ("slope", "snaps") if key in st}
        res = None
        try:
            res = self._reach(work, float(self.path[k - 1]), float(self.path[k]), k, st, counts, 0)
        finally:
            if res is None:  # it flowed, or failed
                for key in ("slope", "snaps"):
                    st.pop(key, None)
                st.update(before)
        if res is None:
            return None, gem
        for n, v in counts.items():
            setattr(res, n, v)
        return res, work

    def _reach(self, gem, start, target, k, st, counts, depth):
        try:
            return self._solve(gem, target, k, st, counts)
        except _Flow as flow:
            if depth >= self.max_cuts:  # a flow, also from a sub-step 1/16 of the step
                st["done"] = True
                st["liquefaction"] = {"criterion": "flow", "step": k - 1, "cycle": (k - 1) / self.per,
                                      "tau_target": target, "tau_reached": flow.tau}
                return None
        except ConvergenceError as exc:
            if depth >= self.max_cuts:
                raise ConvergenceError(f"{exc} (after {depth} halvings of the step's change of τ)",
                                       residual=exc.residual, state=exc.state) from exc
        mid = 0.5 * (start + target)
        counts["substeps"] += 1
        if self._reach(gem, start, mid, k, st, counts, depth + 1) is None:
            return None
        return self._reach(gem, mid, target, k, st, counts, depth + 1)

    def _solve(self, gem, target, k, st, counts):
        """Commit on ``gem`` the driven strain s whose constant-volume trial has
        ``|τ - target| <= stress_tol × p0``: Newton's method on the trials' exact tangents
        (``dτ/ds``), safeguarded by bisection once the target is bracketed. Every trial starts
        from the committed state, so the step is the strain-controlled step of the s found.
        Where no ``|s| <= strain_limit`` reaches the target (the trials' τ levels off short of
        it: flow) it raises :class:`_Flow`."""
        tol = self.stress_tol * self.p
        r0 = self._tau(gem.stress) - target
        elastic = self._slope(st["initial"]["initial_tangent"], 0.0)
        if not (math.isfinite(elastic) and elastic != 0.0):
            raise InputError(f"the cell's initial tangent gives dτ/ds = {elastic!r}: no stiffness in shear, no "
                             "stress-controlled test")
        slope = st.get("slope", elastic)
        if not slope * elastic > 0:  # the last tangent softens: guess with the elastic one
            slope = elastic
        direction = math.copysign(1.0, -r0 * elastic)  # the sense of s that moves τ towards the target
        lo, hi = 0.0, None  # lo: the largest |s| with r of r0's sign; hi: one with the other sign
        s = -r0 / slope
        failures, best, ends, last = 0, -math.inf, {}, math.inf
        for _ in range(self.max_trials):
            st["trials"] += 1
            try:
                res = gem.trial(self._increment(s))
            except ConvergenceError:
                failures += 1
                if failures > 8:
                    raise
                s = 0.5 * (s + lo)  # back towards the side that converged
                continue
            for n in counts:
                if n != "substeps":
                    counts[n] += getattr(res, n)
            r = self._tau(res.stress) - target
            best = max(best, -math.copysign(1.0, r0) * r)
            if abs(r) <= tol:
                gem.commit()
                st["slope"] = self._slope(res.tangent, s)
                return res
            g = self._slope(res.tangent, s)
            if r * r0 > 0:
                lo = s
            else:
                hi = s
            ends[r * r0 > 0] = (s, r, g, gem.kept_trial(), res)
            newton = s - r / g if g != 0.0 else math.nan
            if hi is None:  # not bracketed: Newton while it heads on and halves |τ - τ*|, at most 4 times
                # further, else doubling (a plateau of τ that the tangent does not see)
                if abs(s) >= self.strain_limit:
                    raise _Flow(target - math.copysign(1.0, r0) * best)
                if not (math.isfinite(newton) and (newton - s) * direction > 0):
                    newton = 2.0 * s
                elif abs(r) > 0.5 * last:
                    newton = direction * max(abs(newton), 2.0 * abs(s))
                s = direction * min(abs(newton), 4.0 * abs(s), self.strain_limit)
            else:
                a, b = min(lo, hi), max(lo, hi)
                if b - a <= 1e-13 * max(abs(a), abs(b)):
                    for end in (ends[False], ends[True]):
                        res = self._walk(gem, end, target, tol, st, counts)
                        if res is not None:
                            return res
                    s, r, g, kept, res = ends[False]
                    if abs(r) <= self.snap_tol * self.p:  # the equilibrium past the target: a snap
                        gem.restore_trial(kept)
                        gem.commit()
                        st["slope"] = g
                        st.setdefault("snaps", []).append({"step": k, "tau_target": target, "tau": target + r,
                                                           "error": abs(r) / self.p})
                        return res
                    raise ConvergenceError(
                        f"GEM cyclic_stress test: τ jumps across its target {target:.6g} Pa, from "
                        f"{target + ends[True][1]:.6g} to {target + ends[False][1]:.6g} Pa, at the driven strain "
                        f"increment {s:.6g} (two equilibria of the cell, neither at the target)",
                        residual=abs(r) / self.p, state=gem.cell())
                # bisection where Newton leaves the bracket or did not halve |τ - τ*| (it can cycle)
                s = newton if a < newton < b and abs(r) <= 0.5 * last else 0.5 * (a + b)
            last = abs(r)
        raise ConvergenceError(
            f"GEM cyclic_stress test: τ did not reach its target {target:.6g} Pa within {self.max_trials} trials "
            f"(last error {abs(r):.3g} Pa, tolerance {tol:.3g} Pa)", residual=abs(r) / self.p, state=gem.cell())

    def _walk(self, gem, end, target, tol, st, counts, trials=12):
        """Where τ jumps across the target between two trials (two branches of equilibria from
        the committed state), Newton's method along one branch from its trial ``end`` (s, r,
        dτ/ds, the kept trial), each trial starting from the one before: the branch's state at
        the target, committed, or None where the branch does not get there."""
        s, r, g, kept, _ = end
        gem.restore_trial(kept)
        for _ in range(trials):
            if not (math.isfinite(g) and g * self._slope(st["initial"]["initial_tangent"], 0.0) > 0):
                return None
            s -= r / g
            st["trials"] += 1
            try:
                res = gem.trial(self._increment(s))
            except ConvergenceError:
                return None
            for n in counts:
                if n != "substeps":
                    counts[n] += getattr(res, n)
            r, g = self._tau(res.stress) - target, self._slope(res.tangent, s)
            if abs(r) <= tol:
                gem.commit()
                st["slope"] = g
                return res
        return None

    def after_step(self, k, result, st):
        st["log"][-1]["trials"] = st.get("trials", 1)
        rows = st["rows"]
        if st.get("liquefaction") is None:
            window = [r[self.column] for r in rows[max(0, k - self.per):]]
            criterion = ("pore pressure" if rows[-1]["p"] <= self.liquefied_ratio * rows[0]["p"] else
                         "strain" if max(window) - min(window) >= self.strain_limit else None)
            if criterion:
                st["liquefaction"] = {"criterion": criterion, "step": k, "cycle": k / self.per}
        if self.stop and st.get("liquefaction"):
            st["done"] = True

    def summarize(self, curve, st):
        s = super().summarize(curve, st)
        tau, _ = curves.cyclic_shear(curve, self.shear)
        n = len(tau)
        liq = st.get("liquefaction") or {}
        trials = [l.get("trials", 1) for l in st["log"]]
        s.update({"strain_limit": self.strain_limit, "stress_tol": self.stress_tol,
                  "max_stress_error": float(np.max(np.abs(tau[1:] - self.path[1:n])) / self.p) if n > 1 else 0.0,
                  "liquefaction_criterion": liq.get("criterion"), "liquefaction_cycle": liq.get("cycle"),
                  "flow_tau_reached": liq.get("tau_reached"),
                  "trials": int(sum(trials)), "trials_per_step": float(np.mean(trials)) if trials else 0.0,
                  "snaps": list(st.get("snaps", [])),
                  "max_snap_error": max((x["error"] for x in st.get("snaps", [])), default=0.0),
                  "stopped_at_liquefaction": bool(st.get("done") and liq)})
        return s

    def plot(self, curve, path):
        plot_cyclic(curve, self.per, path, f"GEM stress-controlled cyclic undrained ({self.shear} shear), "
                                           f"{self.cell.n_grains} grains, p0 = {self.p / 1e6:.4g} MPa, "
                                           f"τa/p0 = {self.amplitude:.3g}", self.shear)


#: Columns of a cyclic test's per-cycle CSV (:func:`yade_fe2.curves.cyclic_summary`).
CYCLE_COLUMNS = ("cycle", "tau_amplitude", "stress_ratio_amplitude", "gamma_amplitude", "shear_modulus",
                 "damping_ratio", "p_end", "ru_end", "ru_max")


def write_cycles(rows, path):
    """The per-cycle figures of a cyclic test (GEM's or DEM's: ``summary["cycles"]``) as CSV of
    :data:`CYCLE_COLUMNS`, written atomically."""
    import csv

    tmp = f"{path}.tmp{os.getpid()}"
    with open(tmp, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(CYCLE_COLUMNS)
        for r in rows:
            w.writerow([r["cycle"]] + [repr(float(r[n])) for n in CYCLE_COLUMNS[1:]])
    os.replace(tmp, path)


def plot_cyclic(curve, steps_per_cycle, path, title, shear="axial"):
    """PNG of a cyclic undrained curve (GEM's or DEM's): the loops τ–γ
    (:func:`yade_fe2.curves.cyclic_shear`), the effective stress path τ–p, and the pore pressure
    ratio r_u = 1 - p/p0 against the cycles."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tau, gamma = curves.cyclic_shear(curve, shear)
    tau, gamma = tau / 1e3, 100.0 * gamma
    p = curve["p"]
    fig, (a1, a2, a3) = plt.subplots(1, 3, figsize=(14, 4.2))
    a1.plot(gamma, tau, "-", lw=0.9)
    a1.set_xlabel("shear strain " + ("γ = εxx - εyy" if shear == "axial" else "γxy") + " [%]")
    a1.set_ylabel("shear stress " + ("τ = (σxx - σyy)/2" if shear == "axial" else "τ = σxy") + " [kPa]")
    a2.plot(p / 1e3, tau, "-", lw=0.9, color="C1")
    a2.set_xlabel("mean effective stress p [kPa]")
    a2.set_ylabel("τ [kPa]")
    a2.set_xlim(left=0.0)
    a3.plot(np.arange(len(p)) / steps_per_cycle, 1.0 - p / p[0], "-", lw=0.9, color="C2")
    a3.set_xlabel("cycles")
    a3.set_ylabel("pore pressure ratio r_u = 1 - p/p0")
    a3.set_ylim(top=1.0)
    for a in (a1, a2, a3):
        a.grid(alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def cyclic(cell, amplitude=1e-3, cycles=10, steps_per_cycle=40, pressure=None, options=None, out=None,
           progress=None, resume=False, *, stop_at_liquefaction=True, liquefied_ratio=0.05, shear="axial"):
    """Strain-controlled cyclic undrained (constant-volume) test of ``cell`` by GEM.

    The cell is first consolidated isotropically to ``σ = (-p0, -p0, 0)`` (not part of the
    curve). With ``shear="axial"`` (the 2D cyclic triaxial test) ``ε_yy`` then follows a
    triangular wave of ``amplitude``, compression first (0 → -a → +a → 0,
    :func:`yade_fe2.curves.cyclic_path`), in ``steps_per_cycle`` equal steps per cycle, with the
    cell's area held exactly (as :func:`undrained`) and ``γ_xy = 0``; with ``shear="simple"``
    (cyclic simple shear) ``γ_xy`` follows it, positive first, with ``Δε_xx = Δε_yy`` of second
    order that hold the area exactly. Every step ends in static equilibrium. A contractive cell loses mean stress cycle after cycle
    (cyclic liquefaction); the test stops at the first row with ``p <= liquefied_ratio × p0``
    unless ``stop_at_liquefaction`` is False.

    Parameters
    ----------
    cell, options, out, progress, resume :
        As :func:`biaxial` (the files are ``gem_cyclic.*``, and ``gem_cyclic_cycles.csv``: one
        row per complete cycle, :data:`CYCLE_COLUMNS`).
    amplitude : float
        Amplitude of the driven strain (``-ε_yy`` or ``γ_xy``), in (0, 0.05].
    cycles : int
        Number of cycles.
    steps_per_cycle : int
        GEM steps per cycle, a multiple of 4.
    pressure : float, optional
        p0 [Pa], compression positive; default the cell's mean stress.

    Returns
    -------
    dict
        As :func:`biaxial`; the summary has the figures of :func:`yade_fe2.curves.cyclic_summary`
        (per cycle: shear stress amplitude, cyclic stress ratio, secant shear modulus, damping
        ratio, pore pressure ratio; the cycle of liquefaction), plus ``shear_modulus_tangent``
        (the exact initial tangent's for that shear, the small-strain G_max) and
        ``stopped_at_liquefaction``.
    """
    return _Cyclic(cell, amplitude, cycles, steps_per_cycle, pressure, options, out, progress, resume,
                   stop_at_liquefaction, liquefied_ratio, shear).run()


def cyclic_stress(cell, stress_ratio=0.2, cycles=20, steps_per_cycle=40, pressure=None, options=None, out=None,
                  progress=None, resume=False, *, strain_limit=0.05, stop_at_liquefaction=True, liquefied_ratio=0.05,
                  shear="axial", stress_tol=1e-6, snap_tol=5e-3):
    """Stress-controlled cyclic undrained (constant-volume) test of ``cell`` by GEM: the cyclic
    triaxial (``shear="axial"``) or cyclic simple shear (``"simple"``) test at a fixed cyclic
    stress ratio, whose cycles to liquefaction make the liquefaction resistance curve.

    The cell is first consolidated isotropically to ``σ = (-p0, -p0, 0)``. The shear stress of
    :func:`yade_fe2.curves.cyclic_shear` (``τ = (σxx - σyy)/2``, positive in axial compression,
    or ``τ = σxy``) then follows a triangular wave of amplitude ``τa = stress_ratio × p0``,
    0 → +τa → -τa → 0, in ``steps_per_cycle`` equal steps per cycle. Each step is a
    constant-volume step of :func:`cyclic` (area held exactly) whose driven strain increment
    (``Δε_yy`` or ``Δγ_xy``) is solved so that ``|τ - τ*| <= stress_tol × p0``: Newton's method on
    the exact tangent over strain-controlled trials from the committed state, with bisection once
    the target is bracketed. Every step ends in static equilibrium.

    Liquefaction, the first of: ``p <= liquefied_ratio × p0`` (``"pore pressure"``); a double
    amplitude of the driven strain (``ε_yy`` or ``γ_xy``, over the last cycle's rows) of at least
    ``strain_limit`` (``"strain"``; 5 % by default, the laboratory criterion); or ``"flow"``: no
    driven strain increment up to ``strain_limit`` brings τ to its target (the cell's shear
    strength has fallen below τa), which ends the test whatever ``stop_at_liquefaction``. The
    test stops at the first unless ``stop_at_liquefaction`` is False.

    Parameters
    ----------
    cell, options, out, progress, resume, liquefied_ratio, shear :
        As :func:`cyclic` (the files are ``gem_cyclic_stress.*`` and ``gem_cyclic_stress_cycles.csv``).
    stress_ratio : float
        The cyclic stress ratio ``τa/p0``, in (0, 1).
    cycles, steps_per_cycle :
        Cycles at most, and steps per cycle (a multiple of 4).
    strain_limit : float
        Double amplitude of the driven strain at liquefaction, and the largest driven strain
        increment of one step, in (0, 0.5].
    stress_tol : float
        Tolerance on τ relative to p0, in (0, 0.01].
    snap_tol : float
        Where τ jumps across its target between two equilibria of the cell (at strain increments
        that bisection brings together to round-off, and Newton's method along either branch
        does not reach the target), the step ends in the equilibrium past the target if it misses
        it by at most ``snap_tol × p0`` (a *snap*, listed in the summary's ``snaps``), as a
        servo-controlled test overshoots at a collapse; else, or with 0, the step's change of τ is
        halved (4 times at most) and the test stops with ConvergenceError if that does not help.

    Returns
    -------
    dict
        As :func:`cyclic`; the summary adds ``liquefaction_criterion`` and ``liquefaction_cycle``
        (the fractional cycle ``N_L``, or None), ``flow_tau_reached`` (where it flowed: the τ of
        its trials closest to the target, the cell's strength there), ``max_stress_error`` (max
        ``|τ - τ*|/p0`` over the rows, snaps included), ``snaps`` (``step``, ``tau_target`` (the
        step's, or one of its sub-steps'), ``tau``, ``error`` over p0 of each) and ``max_snap_error``, ``trials`` and
        ``trials_per_step`` (strain-controlled trials of the steps).
    """
    return _CyclicStress(cell, stress_ratio, cycles, steps_per_cycle, pressure, options, out, progress, resume,
                         strain_limit, stop_at_liquefaction, liquefied_ratio, shear, stress_tol, snap_tol).run()


# -- consolidation ----------------------------------------------------------------------------------
class _Consolidate(_Test):
    name = "consolidate"

    def __init__(self, cell, pressure, steps, options, out, progress, resume):
        _check_cell(cell)
        if pressure is None:
            raise InputError("pressure must be given [Pa], compression positive")
        _check_positive("pressure", pressure)
        self.pressure = float(pressure)
        if steps is not None:
            _check_steps(steps)
        else:
            p0 = -0.5 * float(np.sum(structure.love_stress(cell)[:2]))
            if not p0 > 0:
                raise InputError("the cell is not in compression: give steps explicitly")
            steps = max(1, math.ceil(abs(math.log(self.pressure / p0)) / math.log(CONSOLIDATION_RATIO) - 1e-9))
        self.steps = int(steps)
        super().__init__(cell, options, out, progress, resume, {"pressure": self.pressure, "steps": self.steps})

    def prepare(self, gem):
        # equilibrium at the cell's own stress: the converged row 0
        return _consolidation(gem, gem.stress, 1, "consolidation")

    def control(self, k, st):
        s0 = np.asarray(st["initial_stress"])
        goal = s0 + (np.array([-self.pressure, -self.pressure, 0.0]) - s0) * (k / self.steps)
        return np.zeros(3), (True, True, True), goal

    def describe(self, k):
        return f"to the isotropic pressure {self.pressure:.6g} Pa, step {k} of {self.steps} of the ramp"

    def summarize(self, curve, st):
        p = curve["p"]
        ev = curve["ev"]
        bulk = float((p[-1] - p[0]) / (ev[-1] - ev[0])) if ev[-1] != ev[0] else math.nan
        return {"pressure": self.pressure, "final_p": float(p[-1]), "final_stress": [float(curve[n][-1])
                for n in ("sxx", "syy", "sxy")],
                "pressure_error": float(max(abs(curve["sxx"][-1] + self.pressure), abs(curve["syy"][-1] + self.pressure),
                                            abs(curve["sxy"][-1])) / self.pressure),
                "final_ev": float(ev[-1]), "secant_bulk_modulus": bulk,
                "initial_void_ratio": float(curve["void_ratio"][0]), "final_void_ratio": float(curve["void_ratio"][-1]),
                "final_coordination": float(curve["coordination"][-1])}

    def plot(self, curve, path):
        _plot_two(curve["p"] / 1e6, 100.0 * curve["ev"], curve["void_ratio"], "mean stress p [MPa]",
                  "volumetric strain εv [%]", "void ratio e", path,
                  f"GEM isotropic consolidation, {self.cell.n_grains} grains, to {self.pressure / 1e6:.4g} MPa")


def consolidate(cell, pressure, steps=None, options=None, out=None, progress=None, resume=False):
    """Isotropic consolidation of ``cell`` by GEM to ``σ = (-pressure, -pressure, 0)``.

    Row 0 is the cell brought to GEM equilibrium at its own stress; ``steps`` stress-controlled
    steps then ramp the stress linearly to the target (default: one step per 25 % change of p).
    The result's ``gem.cell()`` is the consolidated cell (to save with :meth:`Cell.save`).
    Parameters and return value as :func:`biaxial`; the summary has ``final_p``,
    ``pressure_error``, ``final_ev``, ``secant_bulk_modulus``, void ratios and coordination.
    """
    return _Consolidate(cell, pressure, steps, options, out, progress, resume).run()


# -- simple shear -----------------------------------------------------------------------------------
class _Shear(_Test):
    name = "shear"

    def __init__(self, cell, gamma, steps, normal_stress, options, out, progress, resume, initial_steps,
                 fit_strain):
        _check_cell(cell)
        if isinstance(gamma, bool) or not isinstance(gamma, (int, float, np.floating)) or not (
                math.isfinite(gamma) and 0 < gamma <= 1.0):
            raise InputError(f"gamma (engineering shear strain) must be in (0, 1], got {gamma!r}")
        _check_steps(steps)
        _check_positive("normal_stress", normal_stress)
        self.normal_stress = None if normal_stress is None else float(normal_stress)
        if normal_stress is None:
            p = -float(structure.love_stress(cell)[1])
            if not p > 0:
                raise InputError("the cell is not in compression (σ_yy >= 0): give normal_stress explicitly")
        else:
            p = self.normal_stress
        self.p = p
        self.steps = int(steps)
        self.fit_strain = float(fit_strain)
        self.schedule = strain_schedule(float(gamma), self.steps, initial_steps, fit_strain)
        super().__init__(cell, options, out, progress, resume,
                         {"gamma": float(gamma), "steps": self.steps, "normal_stress": self.normal_stress,
                          "initial_steps": int(initial_steps), "fit_strain": self.fit_strain})

    def prepare(self, gem):
        return _consolidation(gem, [-self.p, -self.p, 0.0], None, "shear test")

    def initial_figures(self, gem):
        C = gem.copy().trial(np.zeros(3)).tangent
        held = [1] if self.normal_stress is not None else []
        de, ds = drained_tangent(C, 2, held)
        return {"shear_modulus_tangent": float(ds[2]), "initial_tangent": C.tolist()}

    def control(self, k, st):
        dg = self.schedule[k] - self.schedule[k - 1]
        if self.normal_stress is None:
            return np.array([0.0, 0.0, dg]), (False, False, False), None
        prev = st["prev_de"]
        deyy = 0.0 if prev is None or prev[2] == 0 else prev[1] * dg / prev[2]
        return np.array([0.0, deyy, dg]), (False, True, False), np.array([0.0, -self.normal_stress, 0.0])

    def describe(self, k):
        how = "constant volume" if self.normal_stress is None else f"σn = {self.normal_stress:.6g} Pa"
        return f"shear strain γ {100 * self.schedule[k - 1]:.4g} % -> {100 * self.schedule[k]:.4g} %, {how}"

    def summarize(self, curve, st):
        g = curve["gxy"] - curve["gxy"][0]
        tau = curve["sxy"]
        sn = -curve["syy"]
        ratio = np.abs(tau) / sn
        sel = np.abs(g) <= self.fit_strain
        if sel.sum() < 2:
            sel = np.arange(len(g)) < 2
        G = float(np.polyfit(g[sel], tau[sel] - tau[0], 1)[0])
        k = int(np.nanargmax(ratio))
        kr = int(np.nanargmax(curve["stress_ratio"]))
        r = float(curve["stress_ratio"][kr])
        return {"shear_modulus": G, "peak_shear_ratio": float(ratio[k]), "peak_shear_strain": float(g[k]),
                "peak_shear_friction_deg": math.degrees(math.atan(ratio[k])),
                "peak_stress_ratio": r, "peak_friction_deg": math.degrees(math.asin((r - 1.0) / (r + 1.0))),
                "normal_stress": self.normal_stress, "initial_pressure": self.p,
                "gamma": float(self.schedule[-1]), "final_ev": float(curve["ev"][-1]),
                "final_syy": float(curve["syy"][-1])}

    def plot(self, curve, path):
        how = "constant volume" if self.normal_stress is None else f"σn = {self.normal_stress / 1e6:.4g} MPa"
        second = 100.0 * curve["ev"] if self.normal_stress is not None else -curve["syy"] / 1e6
        label = "volumetric strain εv [%]" if self.normal_stress is not None else "normal stress -σyy [MPa]"
        _plot_two(100.0 * curve["gxy"], np.abs(curve["sxy"]) / -curve["syy"], second, "shear strain γxy [%]",
                  "|τxy| / σn", label, path, f"GEM simple shear, {self.cell.n_grains} grains, {how}")


def shear(cell, gamma=0.1, steps=100, normal_stress=None, options=None, out=None, progress=None, resume=False,
          *, initial_steps=5, fit_strain=2.5e-4):
    """Simple shear of ``cell`` by GEM: ``γ_xy`` driven to ``gamma`` in ``steps`` steps, ``ε_xx = 0``.

    With ``normal_stress`` None: constant volume (``ε_yy = 0``) from the isotropic state at the
    cell's ``-σ_yy``; otherwise ``σ_yy`` held at ``-normal_stress`` after an isotropic
    consolidation to it. Parameters and return value as :func:`biaxial`; the summary has
    ``shear_modulus`` (fit over ``fit_strain``), ``shear_modulus_tangent``, ``peak_shear_ratio``
    (max ``|σxy|/σn``) and its angle ``peak_shear_friction_deg``, ``peak_stress_ratio`` (σ1/σ3).
    """
    return _Shear(cell, gamma, steps, normal_stress, options, out, progress, resume, initial_steps,
                  fit_strain).run()

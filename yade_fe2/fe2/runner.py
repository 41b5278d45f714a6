"""What every ready FE² case shares: its output folder, run configuration, observers (curve,
localization, VTK, HDF5, PNG, cell snapshots), the solve and the summary of the solver's counts.

A case (:mod:`.biaxial`, :mod:`.footing`) builds its :class:`~yade_fe2.fe2.model.Model`, its
curve observer and its named Gauss points, then calls :func:`run_case`.
"""
from __future__ import annotations

import dataclasses
import glob
import inspect
import math
import os

import numpy as np

from ..curves import CurveWriter
from ..errors import InputError
from .driver import run_problem
from .output import CellSnapshots, Hdf5Results, LocalizationLog, Plots, VtkSeries

__all__ = ["SOLVER_DEFAULTS", "CurveObserver", "split_case", "cell_points", "run_case", "case_summary"]

#: Keywords of :func:`run_case` passed on to the macro :class:`~yade_fe2.fe2.solver.Solver`, with
#: their defaults (those of :func:`~yade_fe2.fe2.driver.run_problem`).
SOLVER_DEFAULTS = {name: inspect.signature(run_problem).parameters[name].default for name in (
    "tol", "max_iter", "max_cutbacks", "accept_tol", "follow_tol", "last_follow_tol", "line_search",
    "collapse_jump", "last_follow_iter", "max_strain_change", "grow_after")}

#: Solver settings that enter a run's configuration (compared on resume) only where they differ
#: from their defaults, so that a run stopped before the setting existed resumes as if it had had
#: it (see :class:`~yade_fe2.fe2.solver.Solver`).
_CONFIG_IF_CHANGED = ("last_follow_tol", "line_search", "collapse_jump", "last_follow_iter",
                      "max_strain_change", "grow_after")


class CurveObserver:
    """Observer writing a case's curve, ``curve.csv``: a row of ``columns`` per converged step,
    flushed as it comes (a resumed run writes the file again from the checkpoint's rows).

    A case gives :meth:`quantities` (its own columns of a step record) and ``plot(plt)`` (the
    figure of ``curve.png``); every row also holds the volume-weighted means of the points'
    ``coordination``, ``sliding_fraction`` and ``void_ratio`` (NaN if the laws do not report
    them), the Newton ``iterations``, the final ``residual`` and the ``wall_time``.
    """

    name = "curve"

    def __init__(self, path, model, case, columns):
        self.path = path
        self.model = model
        self.case = case
        self.columns = tuple(columns)
        self.rows = []
        self._writer = None

    def quantities(self, rec):
        """The case's own columns of the step record ``rec`` (a dict)."""
        raise NotImplementedError

    def row(self, solver, rec):
        row = {"step": rec.step, **self.quantities(rec)}
        w = self.model.point_volumes
        for name in ("coordination", "sliding_fraction", "void_ratio"):
            v = rec.fields.get(name)
            row[name] = float(np.sum(w * v) / np.sum(w)) if v is not None and np.all(np.isfinite(v)) else math.nan
        row["iterations"] = rec.iterations
        row["residual"] = rec.residuals[-1] if rec.residuals else solver.initial_residual
        row["wall_time"] = rec.wall_time
        return row

    def start(self, solver, state):
        self.rows = [] if state is None else [dict(r) for r in state]
        self._writer = CurveWriter(self.path, columns=self.columns)
        for r in self.rows:
            self._writer.write(r)

    def record(self, solver, rec):
        r = self.row(solver, rec)
        self.rows = [x for x in self.rows if x["step"] < rec.step] + [r]
        self._writer.write(r)

    def state(self):
        return [dict(r) for r in self.rows]

    def finish(self, solver):
        if self._writer is not None:
            self._writer.close()
            self._writer = None


def split_case(cls, case, kw):
    """``(case, rest)``: the case (a ``cls`` dataclass) given as ``case`` or as its fields among the
    keywords ``kw``, and the keywords left (those of :func:`run_case`)."""
    names = {f.name for f in dataclasses.fields(cls)}
    fields = {k: kw[k] for k in kw if k in names}
    rest = {k: v for k, v in kw.items() if k not in names}
    if case is None:
        return cls(**fields), rest
    if fields:
        raise InputError("give either case= or the case fields as keywords, not both")
    return case, rest


def cell_points(model, named, save_cells):
    """Gauss points whose cell is saved every step: ``save_cells`` is ``"none"``, a name of
    ``named`` (a dict ``name -> (x, y)``: the point nearest it) or point indices."""
    if save_cells in (None, "none", ""):
        return []
    key = "centre" if save_cells == "center" else save_cells
    if isinstance(key, str) and key in named:
        return [model.nearest_point(named[key])]
    try:
        pts = [int(v) for v in (save_cells.split(",") if isinstance(save_cells, str) else save_cells)]
    except (TypeError, ValueError):
        names = ", ".join(f"'{n}'" for n in named)
        raise InputError(f"save_cells must be {names}, 'none' or point indices, got {save_cells!r}") from None
    bad = [p for p in pts if not 0 <= p < model.n_points]
    if bad:
        raise InputError(f"save_cells: points {bad} outside 0..{model.n_points - 1}")
    return pts


def run_case(out, model, factory, steps, curve, config, *, cells=(), mode="serial", workers=1, resume=False,
             overwrite=False, vtk=True, hdf5=True, plots=True, plot_every=None, progress=None, comm=None,
             **solver):
    """Solve ``model`` with the point laws of ``factory`` in ``steps`` load steps, writing to ``out``.

    ``curve`` is the case's curve observer (``rows``, and ``plot(plt)`` for ``curve.png``);
    ``config`` the case's parameters, compared on resume (the solver settings are added to it);
    ``cells`` the Gauss points whose cells are saved; ``solver`` the keywords of
    :data:`SOLVER_DEFAULTS`. Returns ``(solver, localization)``, or None on MPI ranks other than 0.
    """
    unknown = set(solver) - set(SOLVER_DEFAULTS)
    if unknown:
        raise TypeError(f"unknown keywords {sorted(unknown)}: not a field of the case, nor a setting of the run "
                        f"or of the solver ({', '.join(SOLVER_DEFAULTS)})")
    kw = dict(SOLVER_DEFAULTS, **solver)
    if mode not in ("serial", "processes", "mpi"):
        raise InputError(f"unknown mode {mode!r}; use 'serial', 'processes' or 'mpi'")
    checkpoint = os.path.join(out, "checkpoint.pkl")
    is_root = True
    if mode == "mpi":
        if comm is None:
            from mpi4py import MPI

            comm = MPI.COMM_WORLD
        is_root = comm.Get_rank() == 0
    if is_root:
        os.makedirs(out, exist_ok=True)
        for stale in glob.glob(os.path.join(out, "*.tmp[0-9]*")) + glob.glob(os.path.join(out, "vtk", "*.tmp[0-9]*")):
            os.remove(stale)  # left by a killed run (files are written to a temporary and renamed)
        if os.path.exists(checkpoint) and not (resume or overwrite):
            raise InputError(f"{out!r} already holds a run (checkpoint.pkl); pass --resume to continue "
                             "it, --overwrite to start again, or choose another output folder")
    config = dict(config, tol=kw["tol"], max_iter=kw["max_iter"], max_cutbacks=kw["max_cutbacks"],
                  follow_tol=kw["follow_tol"], model=model.describe())
    if kw["accept_tol"] is not None:
        config["accept_tol"] = kw["accept_tol"]
    for name in _CONFIG_IF_CHANGED:
        if kw[name] != SOLVER_DEFAULTS[name]:
            config[name] = kw[name]
    localization = LocalizationLog(os.path.join(out, "localization.csv"), model)
    cells = list(cells)

    def observers(points):
        obs = [curve, localization]
        if vtk:
            obs.append(VtkSeries(out, model))
        if hdf5:
            obs.append(Hdf5Results(os.path.join(out, "results.h5"), model, config, curve))
        if plots:
            obs.append(Plots(out, model, curve, every=plot_every or max(1, steps // 10)))
        if cells:
            obs.append(CellSnapshots(os.path.join(out, "cells"), points, cells))
        return obs

    if is_root and hasattr(factory, "prepare") and not (resume and os.path.exists(checkpoint)):
        factory.prepare()
    solved = run_problem(model, factory, steps, mode=mode, workers=workers, checkpoint=checkpoint,
                         resume=resume, config=config, observers=observers, progress=progress, comm=comm, **kw)
    return None if solved is None else (solved, localization)


def case_summary(out, done, model, curve, cells, where):
    """The summary keys every case reports, from ``run_case``'s ``done`` and the case's
    ``curve`` observer: the output folder, wall time, Newton iterations and steps; cut-backs,
    followed and collapse steps, capped corrections (the macro rules); the loss of ellipticity
    and the points without stiffness (cells come apart); the cells saved. ``where = (name,
    position)`` names the load measure and gives it for a curve row (``("axial_strain", lambda
    r: -r["eyy"])``): ``ellipticity_lost_<name>`` and ``no_stiffness_first_<name>`` are its
    values at those steps."""
    solver, localization = done
    rows = curve.rows
    loss = localization.first_loss()
    slack = [(r["step"], len(r.get("no_stiffness_points", []))) for r in solver.records]
    lost_step = None if loss is None else int(loss["step"])
    slack_step = next((s for s, n in slack if n), None)
    name, position = where

    def at(step):
        return None if step is None else float(position(next(r for r in rows if r["step"] == step)))

    return {
        "out": out,
        "wall_time": float(rows[-1]["wall_time"]),
        "newton_iterations": int(sum(r["iterations"] for r in rows)),
        "steps": solver.steps,
        "cutbacks": int(sum(r["cutbacks"] for r in solver.records)),
        "loose_steps": solver.loose_steps,
        "followed_steps": solver.followed_steps,
        "last_followed_steps": solver.last_followed_steps,
        "backtracks": solver.backtracks,
        "capped_corrections": solver.capped_corrections,
        "regrown_substeps": solver.regrown_substeps,
        # sub-steps followed because a cell collapsed, and the points whose cells did (Solver)
        "collapse_steps": solver.collapse_steps,
        "collapsed_points": sorted({k for r in solver.records for k in r.get("collapsed_points", ())}),
        "points": model.n_points,
        "elements": model.n_elements,
        "initial_residual": float(solver.initial_residual),
        "resumed": bool(solver.resumed),
        # resumes with other budgets (RESUME_BUDGETS): [{"step", "lam", "changed": {key: [old, new]}}]
        "budget_changes": list(solver.budget_changes),
        # first step where a point's tangent admits a shear band (None: none did)
        "ellipticity_lost_step": lost_step,
        f"ellipticity_lost_{name}": at(lost_step),
        "band_angle_at_loss": None if loss is None else float(loss["mean_band_angle_lost"]),
        "max_lost_fraction": max((r["lost_fraction"] for r in localization.rows), default=0.0),
        # Gauss points whose tangent is zero (GEM cells come apart; Solver warns of them)
        "no_stiffness_steps": sum(1 for _, n in slack if n),
        "max_no_stiffness_points": max((n for _, n in slack), default=0),
        "no_stiffness_first_step": slack_step,
        f"no_stiffness_first_{name}": at(slack_step),
        "cells_saved": cells,
    }

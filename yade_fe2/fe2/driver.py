"""Run any macro problem: build the point set, resume from a checkpoint, solve, clean up."""
from __future__ import annotations

import os

from ..errors import InputError
from .checkpoint import load_checkpoint
from .solver import COLLAPSE_JUMP, FOLLOW_TOL, LAST_FOLLOW_TOL, LINE_SEARCH, MAX_STRAIN_CHANGE, RESUME_BUDGETS, Solver
from .points import make_points

__all__ = ["run_problem"]


def _check_config(saved, current):
    """Raise InputError where the checkpoint's ``saved`` config and the ``current`` one differ
    in anything but the budgets of :data:`~yade_fe2.fe2.solver.RESUME_BUDGETS`."""
    keys = sorted(set(saved) | set(current))
    diff = [f"{k}: checkpoint {saved.get(k)!r} vs now {current.get(k)!r}" for k in keys
            if saved.get(k) != current.get(k) and k not in RESUME_BUDGETS]
    if diff:
        raise InputError("the checkpoint was written by a run with other parameters ("
                         + "; ".join(diff) + "); resume with the same parameters or use a fresh output folder "
                         f"(of the solver's settings only {', '.join(RESUME_BUDGETS)} may change on resume)")


def run_problem(model, factory, steps, *, mode="serial", workers=1, checkpoint=None, resume=False,
                config=None, observers=(), tol=1e-6, max_iter=20, max_cutbacks=6, progress=None,
                comm=None, start_method="fork", accept_tol=None, follow_tol=FOLLOW_TOL,
                last_follow_tol=LAST_FOLLOW_TOL, line_search=LINE_SEARCH, collapse_jump=COLLAPSE_JUMP,
                last_follow_iter=None, max_strain_change=MAX_STRAIN_CHANGE, grow_after=None):
    """Solve a macro problem with the point laws made by ``factory``.

    Parameters
    ----------
    model : Model
        The boundary value problem (mesh, element, prescribed displacements, tractions).
    factory : callable
        Picklable ``factory(point_index) -> PointLaw``; point ``p`` sits at
        ``model.point_coords[p]``.
    steps : int
        Number of load steps.
    mode : {"serial", "processes", "mpi"}
        Where the laws live; with ``"mpi"`` every rank calls this function and ranks other than 0
        serve their points and return None.
    workers : int
        Worker processes for ``mode="processes"``.
    checkpoint : str, optional
        Checkpoint path, written after every converged step.
    resume : bool
        Continue from ``checkpoint`` if it exists (fresh start otherwise). The checkpoint's
        ``config`` must equal ``config`` but for the budgets of
        :data:`~yade_fe2.fe2.solver.RESUME_BUDGETS`.
    config : dict, optional
        Parameters that define the run (compared on resume).
    observers : list or callable
        Output writers, or ``points -> list`` of them (for writers that need the point set).
    tol, max_iter, max_cutbacks, progress, accept_tol, follow_tol, last_follow_tol, line_search, collapse_jump,
    last_follow_iter, max_strain_change, grow_after
        See :class:`~yade_fe2.fe2.solver.Solver`.

    Returns
    -------
    Solver or None
        The finished solver (``records``, ``u``, ``stress``, ...), None on MPI ranks other than 0.

    Examples
    --------
    A strip footing on a layer, pressed down by 1 mm (any quad mesh, any BCs):

    >>> import numpy as np, skfem
    >>> from yade_fe2.fe2 import ElasticFactory, Model, run_problem
    >>> model = Model(skfem.MeshQuad.init_tensor(np.linspace(0, 1, 9), np.linspace(0, 0.5, 5)), "q8")
    >>> model.fix(lambda x: np.isclose(x[1], 0.0))                        # base fixed
    >>> model.fix(lambda x: np.isclose(x[0], 0.0) | np.isclose(x[0], 1.0), "x")
    >>> model.fix(lambda x: np.isclose(x[1], 0.5) & (x[0] < 0.26), "y", value=-1e-3)
    >>> solver = run_problem(model, ElasticFactory(sigma3=0.0), steps=2)
    >>> [r["iterations"] for r in solver.records]
    [0, 1, 1]
    """
    config = dict(config or {})
    is_root = True
    if mode == "mpi":
        if comm is None:
            from mpi4py import MPI

            comm = MPI.COMM_WORLD
        is_root = comm.Get_rank() == 0
    saved = None
    if is_root and resume:
        if checkpoint is None:
            raise InputError("resume needs a checkpoint path")
        if os.path.exists(checkpoint):
            saved = load_checkpoint(checkpoint)
            _check_config(saved["config"], config)
            if len(saved["points"]) != model.n_points:
                raise InputError(f"the checkpoint has {len(saved['points'])} points, the model {model.n_points}")
    points = make_points(factory, model.n_points, mode, workers,
                         states=None if saved is None else saved["points"], comm=comm,
                         start_method=start_method)
    if not points.is_root:
        points.serve()
        return None
    try:
        obs = observers(points) if callable(observers) else list(observers)
        solver = Solver(model, points, steps, tol=tol, max_iter=max_iter, max_cutbacks=max_cutbacks,
                        observers=obs, checkpoint=checkpoint, config=config, progress=progress,
                        accept_tol=accept_tol, follow_tol=follow_tol,
                        last_follow_tol=last_follow_tol, line_search=line_search, collapse_jump=collapse_jump,
                        last_follow_iter=last_follow_iter, max_strain_change=max_strain_change,
                        grow_after=grow_after)
        solver.run(resume_from=saved)
        return solver
    finally:
        points.close()

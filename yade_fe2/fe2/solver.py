"""The macro Newton solver: load steps under displacement control on a
:class:`~yade_fe2.fe2.model.Model` whose Gauss points are a
:class:`~yade_fe2.fe2.points.PointSet`, with full Newton–Raphson on the points' tangents, step
cutback, the rules for stalled iterates past the peak (following, collapse, strain cap), and a
checkpoint after every converged step (see :class:`Solver`).
"""
from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass

import numpy as np
from skfem import condense

from ..errors import ConvergenceError, InputError
from ..localization import Ellipticity, ellipticity
from .model import direct_solve, norm

__all__ = ["Solver", "StepRecord", "no_stiffness", "FOLLOW_TOL", "LAST_FOLLOW_TOL", "LINE_SEARCH",
           "BACKTRACK_GROWTH", "COLLAPSE_JUMP", "MAX_STRAIN_CHANGE", "RESUME_BUDGETS"]

log = logging.getLogger("yade_fe2.fe2")

#: default largest residual of a stalled Newton iterate from which the points follow the
#: iterates (:class:`Solver`)
FOLLOW_TOL = 1e-3
#: default limit that replaces FOLLOW_TOL at the smallest sub-step, where a stall would stop the
#: run (:class:`Solver`)
LAST_FOLLOW_TOL = 3e-2
#: default least stress jump, as a fraction of a point's pressure, that marks its cell as
#: collapsed at the smallest sub-step, where the points then follow the iterates (:class:`Solver`)
COLLAPSE_JUMP = 0.1
#: default largest change of a Gauss point's strain (any component) by one Newton correction
#: (:class:`Solver`); larger corrections are scaled down to it
MAX_STRAIN_CHANGE = 1e-2
#: settings of the run's ``config`` that a resumed run may change: budgets of the search for a
#: step's solution, not parameters of the problem or of its accuracy. A run stopped because a
#: step failed even after its cut-backs can go on with more of them. The path up to the
#: checkpoint is kept; later steps differ from those of an uninterrupted run with the new
#: budgets only where the old ones ran out or, for ``max_cutbacks``, where a sub-step was the
#: smallest under one and not under the other. Each change is kept in ``Solver.budget_changes``.
RESUME_BUDGETS = ("max_iter", "max_cutbacks", "last_follow_iter")
#: default largest number of halvings of a Newton correction (:class:`Solver`): none
LINE_SEARCH = 0
#: a Newton correction is halved when it multiplies the unbalanced force by more than this (:class:`Solver`)
BACKTRACK_GROWTH = 10.0


def no_stiffness(tangent, rtol=1e-12):
    """Points whose tangent is zero: ``max |C| <= rtol`` × the largest ``max |C|`` of the set.

    Such a point carries no stress increment at all; for a GEM cell it means that no contact
    bears load any more (a cell dilated past its loosest packing, its grains apart). The macro
    equilibrium there rests on the neighbouring points; the solver reports such points.
    Returns an ``(n_points,)`` bool array (all True if every tangent is zero)."""
    t = np.abs(np.asarray(tangent, float)).reshape(len(tangent), -1).max(axis=1)
    return t <= rtol * (t.max() if len(t) else 0.0)


@dataclass
class StepRecord:
    """The converged state at the end of a load step (step 0: the initial state)."""

    step: int
    lam: float
    u: np.ndarray
    strain: np.ndarray          # (n_points, 3), total since the start
    stress: np.ndarray          # (n_points, 3)
    tangent: np.ndarray         # (n_points, 3, 3), the committed tangents
    ellipticity: Ellipticity    # the loss-of-ellipticity test of those tangents, point by point
    no_stiffness: np.ndarray    # (n_points,) bool: a zero committed tangent (see no_stiffness())
    reactions: np.ndarray       # (n_dofs,), fint - fext (nonzero on prescribed DOFs)
    fields: dict                # {name: (n_points,)}
    iterations: int             # Newton iterations (linear solves) of the step, all sub-steps
    residuals: list             # relative residual after every trial of the step
    substeps: int
    cutbacks: int
    wall_time: float            # since the start of the run (resumed runs included) [s]
    collapsed_points: tuple = ()  # points whose collapse was followed in the step (see Solver)


class Solver:
    """Load stepping under displacement control with full Newton–Raphson and step cutback.

    Every Newton iteration calls ``points.trial`` with the total strain increment of the step
    (from the committed state). The first iterate of a step is the linear predictor with the
    committed tangents. A step whose Newton iteration fails (no convergence in ``max_iter``,
    divergence, singular tangent, or a point raising :class:`ConvergenceError`) is halved, up
    to ``max_cutbacks`` times; the sub-steps then run to the end of the step. Newton is
    declared failed early when the residual exceeds its first value after 4 iterations
    (divergence) or is not below ``stagnation`` times its value two iterations earlier
    (cycling, e.g. contacts flipping between stick and slip). Increments are
    exact binary fractions of a step, so a resumed run follows the same path bit for bit.

    Past the peak, a cell's stress can jump with its strain increment (a slip cascade that one
    iterate's increment sets off and the next one's does not), so that Newton alternates between
    iterates and stalls on a residual floor however small the step. Where Newton stalls at an
    iterate whose residual is at most ``follow_tol`` (the last one, or else the best one), the
    points are committed at that iterate and then *follow* the iterates: each later
    iterate is solved from the one before and committed, so a cascade once set off stays in the
    cells' history (as it would under a continuous load path), and Newton converges to ``tol``
    with every cell in equilibrium. The
    cells' history then includes the few last Newton corrections of the step as part of its
    load path. Their laws are kept (``points.snapshot``) when the following begins, and
    restored if it fails within ``max_iter`` iterations (then the step is cut back as usual).
    Such (sub-)steps are counted in :attr:`followed_steps` (attempts that failed and were
    rolled back included). At the smallest sub-step (after
    ``max_cutbacks`` halvings), where a stall would stop the run, the limit is
    ``last_follow_tol`` instead (if larger): past the peak the residual floor of a cascade grows
    with localisation (2e-3–3e-2 on the 4 × 8 runs with 200-grain cells), and every step still
    ends in equilibrium to ``tol``. A step that converged before this rule converges the same
    way with it (the rule acts only where the run would have stopped), so a run stopped by an
    earlier version resumes as if it had run with it. Such sub-steps are also counted in
    :attr:`last_followed_steps` and logged as warnings. There the following may also take up to
    ``last_follow_iter`` iterations (default 3 × ``max_iter``) instead of ``max_iter``: in a
    fine mesh past the peak the cells go on rearranging while they follow, some collapsing one
    after another, each raising the residual again (the heterogeneous 8 × 16 mesh-study run
    stopped at 2.6 % after 20 such iterations, its residuals wandering between 2e-5 and 2e-2, and
    with 60 it completes the 4 %, every step at ``tol``).

    A cell can also *collapse*: at a marginally stable equilibrium (a force chain about to
    buckle) a strain increment past a few 1e-5 sends it to another state, its stress jumping by
    a large part of its pressure, far beyond what its tangent predicts. Smaller sub-steps then
    do not lower the residual (the heterogeneous 4 × 8 mesh-study run stalled at 4e-2 from 1/8
    to 1/64 of its step 13, where one 50-grain cell lost 0.25 of its 0.59 MPa under a strain
    increment of 1.5e-4, and kept its stress under 1.5e-5). At the smallest sub-step, an
    iterate at which Newton stalls above ``last_follow_tol`` is followed all the same if a point
    there has collapsed: its stress differs from its committed stress plus tangent times strain
    increment by more than ``collapse_jump`` times its committed pressure, and by more than that
    tangent prediction changes it. The collapse then stays in the cell's
    history, and the step ends in equilibrium to ``tol`` as with any following. Such sub-steps
    are counted in :attr:`collapse_steps` too, their points are listed in the step summaries
    (``collapsed_points``), and a warning names them. As with ``last_follow_tol``, the rule acts
    only where the run would have stopped.

    With ``line_search`` > 0 (off by default), Newton corrections are damped by backtracking:
    where the iterate a correction leads to makes a point fail (a cell that cannot reach
    equilibrium, raising :class:`ConvergenceError`) or multiplies the unbalanced force (the norm
    of the free DOFs' residual force; the relative residual cannot show it, its reference force
    grows too) by more than ``backtrack_growth``, the correction is halved and the points are
    solved again, up to ``line_search`` times (the last try is kept whatever its residual; a
    point failing there fails the iteration as before). A step in which no correction does
    either goes exactly as without the search. Every solve of the points counts as an
    iteration; halvings are counted in :attr:`backtracks`. It is off by default because past
    the peak of the heterogeneous 8 × 16 mesh-study run (50-grain cells) it helped nothing: from
    2.5 % to 4 % both complete, the search with 1405 iterations and 137 halvings against 1012
    iterations without it, and the two paths differ by up to 15 % in q at a step (3 % at 4 %).

    At the smallest sub-step, where a step can no longer be cut back, a Newton correction that
    would change some Gauss point's strain by more than ``max_strain_change`` (any component;
    default 1e-2, four times a whole step of the mesh-study runs) is scaled down to that: where
    the macro stiffness is nearly singular (cells softening and coming apart in a band), a full
    correction can throw a cell far outside small strain. (At larger sub-steps such a correction
    makes its cells fail or Newton stall, and the step is cut back. Applied there too, the cap
    changed the post-peak path of the 4 × 8 / 200-grain run at 0.2 MPa: 3 corrections scaled,
    716 Newton iterations against 497, q within 3.4 %.) On the identical-cell 8 × 16 mesh-study run, a correction while the cells followed
    the iterates asked point 469 for a strain increment of (0.58, −0.31, −1.31); its cell
    then failed every trial ("grains moved beyond the candidate margin") and the run stopped at
    λ = 0.990. Scaled corrections are counted in :attr:`capped_corrections` and logged.
    Corrections below the limit are untouched, so a run that never reaches it at the smallest
    sub-step runs as before.

    With ``grow_after`` (off by default), a cut-back sub-step doubles again after ``grow_after``
    converged sub-steps in a row at its size, once its end lies on the coarser size's grid (so
    increments stay exact binary fractions of a step and a resumed run follows the same path bit
    for bit), back up to the whole step. Without it, the sub-steps keep the size a step was cut
    to until that step's end: past the peak one hard instant of a step can cost it 30 sub-steps
    (on the whole path of ``validation/bench_fe2.py``, a third of its time is in its 6 cut-back
    steps). Growth changes the path of every step that is cut back (the cells see other
    increments). On that path it halves the cut-backs and saves 14–17 % of the iterations, but
    not reliably time (an iteration on a larger sub-step costs more; with cells of seeds 1–3,
    ``validation/grow_after_study.py``, its time moved by −13 % and +16 % where it changed the
    path, within the spread of one measurement against another; README), so it is off by
    default: the validation studies ran without it. Regrowths are counted in
    :attr:`regrown_substeps`.

    With ``accept_tol`` (off by default), an iterate at which Newton stalls (stagnation,
    divergence or ``max_iter``) is accepted instead of cut back if its residual is at most
    ``accept_tol``, or else the best iterate of the step if its residual is:
    for cells that can settle in one of several nearby equilibria, which leave a noise floor on
    the macro residual. Such (sub-)steps are logged as warnings, keep their final
    residual in the step records, and are counted in :attr:`loose_steps`.

    Going back to the best iterate restores the points' trials there where their laws can keep
    them (``keep()`` and ``restore()``, as GEM cells do: the points keep every new best iterate
    at or below ``follow_tol`` or ``accept_tol``); other laws are solved again at it, with the
    residual that gives. A GEM cell's trial starts from its trial before (its predictor and
    factorization), so past the peak the same strains solved again can land in another
    equilibrium: on the whole path of ``validation/bench_fe2.py`` re-solving gave residuals
    above ``follow_tol`` where the best iterate had been at 5.6e-6–7.1e-4, and the step was cut.

    Parameters
    ----------
    model : Model
    points : PointSet
    steps : int
        Number of equal load steps from λ = 0 to 1.
    tol : float
        Convergence tolerance on the relative force residual
        ``‖r_free‖ / max(‖f_int‖, ‖f_ext‖)`` (f_int over all DOFs, reactions included).
    max_iter : int
        Maximum Newton iterations per (sub-)step.
    max_cutbacks : int
        Maximum number of halvings of a step.
    grow_after : int, optional
        Converged sub-steps in a row after which a cut-back sub-step doubles again (see above;
        default None: never, the sub-steps keep their size to the step's end). At least 1.
    stagnation : float
        Factor of the stagnation test (see above), in (0, 1].
    accept_tol : float, optional
        Largest residual at which a stalled Newton iteration is accepted (see above); None (the
        default) never accepts one above ``tol``. Must be >= ``tol``.
    follow_tol : float, optional
        Largest residual of the stalled iterate (or of the best one) from which the
        points follow the iterates (see above; default 1e-3); None never. Must be >= ``tol``.
    last_follow_tol : float, optional
        The same limit at the smallest sub-step (default 3e-2; None: ``follow_tol`` there too).
    max_strain_change : float, optional
        Largest strain change of a Gauss point by one Newton correction at the smallest sub-step
        (see above; default 1e-2); None: no limit.
    last_follow_iter : int, optional
        Largest number of iterations while the points follow at the smallest sub-step (see above;
        default None: 3 × ``max_iter``). Must be >= ``max_iter``.
    collapse_jump : float, optional
        Least stress jump beyond the tangent's prediction, as a fraction of a point's committed
        pressure, that marks a collapsed cell (see above; default 0.1); None: never follow for it.
    line_search : int
        Largest number of halvings of one Newton correction (see above; default 0: none).
    backtrack_growth : float
        Growth factor (> 1) of the unbalanced force above which a correction is halved (default 10).
    observers : sequence
        Objects with ``start(solver, state)``, ``record(solver, rec)``, ``state()``,
        ``finish(solver)`` and a ``name`` (see :mod:`yade_fe2.fe2.output`); ``state()`` is
        stored in the checkpoint and handed back to ``start`` on resume.
    checkpoint : str, optional
        Path of the checkpoint written after every converged (sub-)step.
    config : dict, optional
        Stored in the checkpoint, compared on resume.
    """

    def __init__(self, model, points, steps, tol=1e-6, max_iter=20, max_cutbacks=6,
                 observers=(), checkpoint=None, config=None, progress=None, stagnation=0.9,
                 accept_tol=None, follow_tol=FOLLOW_TOL, last_follow_tol=LAST_FOLLOW_TOL,
                 line_search=LINE_SEARCH, backtrack_growth=BACKTRACK_GROWTH, collapse_jump=COLLAPSE_JUMP,
                 last_follow_iter=None, max_strain_change=MAX_STRAIN_CHANGE, grow_after=None):
        if not (isinstance(steps, (int, np.integer)) and steps >= 1):
            raise InputError(f"steps must be an integer >= 1, got {steps!r}")
        if not (0 < tol < 1):
            raise InputError(f"tol must be in (0, 1), got {tol!r}")
        if not (isinstance(max_iter, (int, np.integer)) and max_iter >= 1):
            raise InputError(f"max_iter must be an integer >= 1, got {max_iter!r}")
        if not (isinstance(max_cutbacks, (int, np.integer)) and 0 <= max_cutbacks <= 30):
            raise InputError(f"max_cutbacks must be an integer in 0..30, got {max_cutbacks!r}")
        if points.n != model.n_points:
            raise InputError(f"the point set has {points.n} points, the model {model.n_points}")
        if not (0 < stagnation <= 1):
            raise InputError(f"stagnation must be in (0, 1], got {stagnation!r}")
        self.stagnation = float(stagnation)
        if accept_tol is not None and not (tol <= accept_tol < 1):
            raise InputError(f"accept_tol must be in [tol, 1) = [{tol!r}, 1), got {accept_tol!r}")
        self.accept_tol = None if accept_tol is None else float(accept_tol)
        self.loose_steps = 0
        if follow_tol is not None and not (tol <= follow_tol < 1):
            raise InputError(f"follow_tol must be in [tol, 1) = [{tol!r}, 1) or None, got {follow_tol!r}")
        self.follow_tol = None if follow_tol is None else float(follow_tol)
        if last_follow_tol is not None and not (tol <= last_follow_tol < 1):
            raise InputError(f"last_follow_tol must be in [tol, 1) = [{tol!r}, 1) or None, got {last_follow_tol!r}")
        self.last_follow_tol = None if last_follow_tol is None else float(last_follow_tol)
        self.followed_steps = 0
        self.last_followed_steps = 0
        if last_follow_iter is None:
            last_follow_iter = 3 * max_iter
        if not (isinstance(last_follow_iter, (int, np.integer)) and last_follow_iter >= max_iter):
            raise InputError(f"last_follow_iter must be an integer >= max_iter = {max_iter!r}, got {last_follow_iter!r}")
        self.last_follow_iter = int(last_follow_iter)
        if collapse_jump is not None and not (isinstance(collapse_jump, (int, float, np.number)) and collapse_jump > 0):
            raise InputError(f"collapse_jump must be a number > 0 or None, got {collapse_jump!r}")
        self.collapse_jump = None if collapse_jump is None else float(collapse_jump)
        self.collapse_steps = 0
        self._step_collapsed = set()
        if not (isinstance(line_search, (int, np.integer)) and 0 <= line_search <= 30):
            raise InputError(f"line_search must be an integer in 0..30 (halvings of a Newton correction), "
                             f"got {line_search!r}")
        self.line_search = int(line_search)
        if not (isinstance(backtrack_growth, (int, float, np.number)) and backtrack_growth > 1):
            raise InputError(f"backtrack_growth must be a number > 1, got {backtrack_growth!r}")
        self.backtrack_growth = float(backtrack_growth)
        self.backtracks = 0
        if max_strain_change is not None and not (isinstance(max_strain_change, (int, float, np.number))
                                                  and max_strain_change > 0):
            raise InputError(f"max_strain_change must be a number > 0 or None, got {max_strain_change!r}")
        self.max_strain_change = None if max_strain_change is None else float(max_strain_change)
        self.capped_corrections = 0
        if grow_after is not None and not (isinstance(grow_after, (int, np.integer)) and grow_after >= 1):
            raise InputError(f"grow_after must be an integer >= 1 (converged sub-steps in a row before a "
                             f"cut-back sub-step doubles) or None (never), got {grow_after!r}")
        self.grow_after = None if grow_after is None else int(grow_after)
        self.regrown_substeps = 0
        self._run_at_level = 0   # converged sub-steps in a row at the current cut-back level
        self.model = model
        self.points = points
        self.steps = int(steps)
        self.tol = float(tol)
        self.max_iter = int(max_iter)
        self.max_cutbacks = int(max_cutbacks)
        self.observers = list(observers)
        self.checkpoint = checkpoint
        self.config = dict(config or {})
        self.progress = progress
        self._unit = 2 ** self.max_cutbacks          # λ = pos / (steps * unit)
        self._den = self.steps * self._unit
        self._free = model.free_dofs
        self._fixed = model.dirichlet_dofs
        self.records = []
        self.budget_changes = []

    # ------------------------------------------------------------------ state
    def _initial_state(self):
        m = self.model
        n = m.n_points
        stress, tangent = self.points.trial(np.zeros((n, 3)))
        self.u = np.zeros(m.n_dofs)
        self.pos, self.step, self.level = 0, 0, 0
        self.stress, self.tangent = np.array(self.points.stress, float), tangent
        self.fint = m.internal_force(self.stress)
        self.wall_base = 0.0
        fext = m.external_force(0.0)
        self.initial_residual = self._residual(self.fint, fext, self._free)
        if self.initial_residual > self.tol:
            log.warning("initial state is not in equilibrium with the loads: relative residual %.3e "
                        "(the first step will equilibrate it)", self.initial_residual)
        self._step_iters, self._step_res, self._step_sub, self._step_cut = 0, [], 0, 0

    def _solver_state(self):
        return {
            "u": self.u, "pos": self.pos, "step": self.step, "level": self.level,
            "stress": self.stress, "tangent": self.tangent, "fint": self.fint,
            "wall_time": self._wall(), "initial_residual": self.initial_residual,
            "step_stats": (self._step_iters, list(self._step_res), self._step_sub, self._step_cut),
            "records": [self._summary(r) for r in self.records],
            "loose_steps": self.loose_steps,
            "followed_steps": self.followed_steps,
            "last_followed_steps": self.last_followed_steps,
            "collapse_steps": self.collapse_steps,
            "step_collapsed": sorted(self._step_collapsed),
            "backtracks": self.backtracks,
            "capped_corrections": self.capped_corrections,
            "regrown_substeps": self.regrown_substeps,
            "run_at_level": self._run_at_level,
            "max_cutbacks": self.max_cutbacks,
            "budget_changes": list(self.budget_changes),
        }

    def _restore(self, s, config):
        """Restore the solver state ``s`` of a checkpoint whose run had the ``config``."""
        self.u, self.pos, self.step, self.level = s["u"], self._rescaled_pos(s, config), s["step"], s["level"]
        self.budget_changes = list(s.get("budget_changes", ()))
        self.stress, self.tangent, self.fint = s["stress"], s["tangent"], s["fint"]
        self.wall_base = s["wall_time"]
        self.loose_steps = s.get("loose_steps", 0)
        self.followed_steps = s.get("followed_steps", 0)
        self.last_followed_steps = s.get("last_followed_steps", 0)
        self.collapse_steps = s.get("collapse_steps", 0)
        self._step_collapsed = set(s.get("step_collapsed", ()))
        self.backtracks = s.get("backtracks", 0)
        self.capped_corrections = s.get("capped_corrections", 0)
        self.regrown_substeps = s.get("regrown_substeps", 0)
        self._run_at_level = s.get("run_at_level", 0)
        self.initial_residual = s["initial_residual"]
        self._step_iters, self._step_res, self._step_sub, self._step_cut = s["step_stats"]
        self.records = list(s["records"])

    def _rescaled_pos(self, s, config):
        """The checkpoint's position ``s["pos"]`` in this run's units: a step is ``2**max_cutbacks``
        units, and a resumed run may have another ``max_cutbacks`` (:data:`RESUME_BUDGETS`)."""
        saved = int(s.get("max_cutbacks", config.get("max_cutbacks", self.max_cutbacks)))
        pos = int(s["pos"])
        if saved <= self.max_cutbacks:
            return pos << (self.max_cutbacks - saved)
        coarse = 1 << (saved - self.max_cutbacks)
        if pos % coarse or s["level"] > self.max_cutbacks:
            raise InputError(f"the checkpoint is in step {s['step'] + 1} at a sub-step of 1/{2 ** s['level']} "
                             f"of a step, finer than max_cutbacks={self.max_cutbacks} allows; resume with "
                             f"max_cutbacks >= {s['level']} (the run had {saved})")
        return pos // coarse

    @staticmethod
    def _summary(rec):
        if isinstance(rec, dict):
            return rec
        return {"step": rec.step, "lam": rec.lam, "iterations": rec.iterations,
                "residuals": list(rec.residuals), "substeps": rec.substeps,
                "cutbacks": rec.cutbacks, "wall_time": rec.wall_time,
                "no_stiffness_points": [int(k) for k in np.flatnonzero(rec.no_stiffness)],
                "collapsed_points": list(rec.collapsed_points)}

    def _wall(self):
        return self.wall_base + (time.perf_counter() - self._t0)

    def _save_checkpoint(self):
        if self.checkpoint is None:
            return
        from .checkpoint import save_checkpoint

        save_checkpoint(self.checkpoint, {
            "config": self.config,
            "solver": self._solver_state(),
            "points": self.points.states(),
            "observers": {o.name: o.state() for o in self.observers},
        })

    # ------------------------------------------------------------------ Newton
    @staticmethod
    def _residual(fint, fext, free=None):
        r = fint - fext
        rf = r if free is None else r[free]
        ref = max(norm(fint), norm(fext), 1e-300)
        size = norm(rf)
        return size / ref if size > 0 else 0.0

    def _linear_solve(self, K, rhs, x0):
        A, b, du, free = condense(K, rhs, x=x0, D=self._fixed)
        du = du.copy()
        du[free] = direct_solve(A, b)
        if not np.all(np.isfinite(du)):
            raise ConvergenceError("the tangent stiffness is singular (non-finite solution)")
        return du

    def _increment(self, pos_new):
        """Newton iteration from the committed state to λ = pos_new/den. Returns the trial state."""
        m = self.model
        lam = pos_new / self._den
        fext = m.external_force(lam)
        dofs, values = m.prescribed(lam)
        x0 = np.zeros(m.n_dofs)
        x0[dofs] = values - self.u[dofs]
        u = self.u + self._linear_solve(m.stiffness(self.tangent), fext - self.fint, x0)
        iterations, residuals = 1, []
        best = (math.inf, None, None)  # (residual, u, state) of the best iterate from the committed state
        kept = False             # the points keep their trials at the best iterate (points.keep)
        base = self.u            # the displacement at which the points are committed
        following = None         # index in `residuals` where the points began to follow
        follow_tol, last = self.follow_tol, False
        smallest = self.level >= self.max_cutbacks  # the smallest sub-step: no cut-back left
        if follow_tol is not None and smallest and (self.last_follow_tol or 0) > follow_tol:
            follow_tol, last = self.last_follow_tol, True
        keep_limit = max(follow_tol or 0.0, self.accept_tol or 0.0)  # where the best iterate may be used

        def evaluate(u):
            stress, tangent = self.points.trial(m.strain(u - base))
            fint = m.internal_force(stress)
            return stress, tangent, fint, self._residual(fint, fext, self._free)

        def unbalanced(fint):
            return norm((fint - fext)[self._free])

        def newton_update(tangent, fint):
            """The next iterate from ``u`` and its state, by the backtracking line search."""
            nonlocal iterations
            du = self._linear_solve(m.stiffness(tangent), fext - fint, np.zeros(m.n_dofs))
            if self.max_strain_change is not None and smallest:
                largest = float(np.abs(m.strain(du)).max())
                if largest > self.max_strain_change:
                    self.capped_corrections += 1
                    log.info("step %d  λ=%.6g  iteration %d: the Newton correction changes a point's strain by "
                             "%.3g, scaled down to max_strain_change %.3g", self.step + 1, lam, iterations,
                             largest, self.max_strain_change)
                    du *= self.max_strain_change / largest
            before = unbalanced(fint)
            for halvings in range(self.line_search + 1):
                iterations += 1
                try:
                    state = evaluate(u + du)
                except ConvergenceError as exc:
                    if halvings == self.line_search:
                        raise
                    why = str(exc)
                else:
                    if halvings == self.line_search:
                        return u + du, state
                    after = unbalanced(state[2])
                    if after <= self.backtrack_growth * before:
                        return u + du, state
                    why = f"unbalanced force {after / before:.3g} times the last"
                self.backtracks += 1
                log.info("step %d  λ=%.6g  iteration %d  %s: halving the Newton correction",
                         self.step + 1, lam, iterations, why)
                du = 0.5 * du

        def again_at_best():
            """The points hold another iterate: back to the best one, restored where the points
            kept it, else solved again (a point's trial can depend on the trials before it)."""
            nonlocal u, iterations
            u = best[1]
            if kept:
                self.points.restore()
                state = best[2]
                log.info("step %d  λ=%.6g  best iterate restored  residual %.3e", self.step + 1, lam, state[3])
            else:
                state = evaluate(u)
                iterations += 1
                log.info("step %d  λ=%.6g  best iterate again  residual %.3e", self.step + 1, lam, state[3])
            residuals.append(state[3])
            return state

        pending = None           # (tangent, f_int) at u when a Newton correction is due
        while True:
            try:
                if pending is None:
                    stress, tangent, fint, res = evaluate(u)
                else:
                    u, (stress, tangent, fint, res) = newton_update(*pending)
                    pending = None
                residuals.append(res)
                log.info("step %d  λ=%.6g  iteration %d  residual %.3e", self.step + 1, lam, iterations, res)
                if not math.isfinite(res):
                    raise ConvergenceError("the force residual is not finite", residual=res)
            except ConvergenceError:
                if following is not None:
                    self.points.rollback()
                raise
            if res <= self.tol:
                return u, stress, tangent, fint, fext, iterations, residuals
            if following is None and res < best[0]:
                best = (res, u, (stress, tangent, fint, res))
                if res <= keep_limit:
                    kept = self.points.keep()
            listed = ", ".join(f"{r:.2e}" for r in residuals)
            stall = None
            if following is not None:
                budget = self.last_follow_iter if smallest else self.max_iter
                if len(residuals) - following > budget:
                    stall = (f"Newton did not converge in {budget} iterations with the points "
                             f"following the iterates (residuals {listed})")
            elif iterations >= self.max_iter:
                stall = f"Newton did not converge in {self.max_iter} iterations (residuals {listed})"
            elif iterations >= 4 and res > residuals[0]:
                stall = f"Newton is diverging (residuals {listed})"
            elif len(residuals) >= 3 and res > self.stagnation * residuals[-3]:
                # no progress over two iterations: typically points flipping between two
                # contact states (stick/slip) from one iterate to the next; a smaller step helps
                stall = f"Newton stagnates (residuals {listed})"
            if stall is None:
                if following is not None:
                    self.points.commit()
                    base = u
                pending = (tangent, fint)
                continue
            if following is None and follow_tol is not None and res > follow_tol >= best[0]:
                stress, tangent, fint, res = again_at_best()
                if res <= self.tol:
                    return u, stress, tangent, fint, fext, iterations, residuals
            collapsed = ()
            if (following is None and follow_tol is not None and res > follow_tol and self.collapse_jump is not None
                    and smallest):
                collapsed, jumps = self._collapses(m.strain(u - base), stress)
            if following is None and follow_tol is not None and (res <= follow_tol or len(collapsed)):
                if len(collapsed):
                    log.warning("step %d  λ=%.6g  %s: the cell of point(s) %s collapsed (stress jump %s of its "
                                "pressure beyond its tangent's prediction); the points follow the iterates from "
                                "residual %.3e", self.step + 1, lam, stall, ", ".join(map(str, collapsed)),
                                ", ".join(f"{j:.2f}" for j in jumps), res)
                    self.collapse_steps += 1
                    self._step_collapsed.update(int(k) for k in collapsed)
                else:
                    (log.warning if last else log.info)(
                        "step %d  λ=%.6g  %s: the points follow the iterates from residual %.3e%s", self.step + 1,
                        lam, stall, res, " (smallest sub-step: last_follow_tol)" if last else "")
                self.points.snapshot()
                self.points.commit()
                base, following = u, len(residuals) - 1
                self.followed_steps += 1
                self.last_followed_steps += int(last)
                pending = (tangent, fint)
                continue
            if following is not None:
                self.points.rollback()
                base, res, kept = self.u, math.inf, False
            if self.accept_tol is not None and res > self.accept_tol and best[0] <= self.accept_tol:
                stress, tangent, fint, res = again_at_best()
            if self.accept_tol is not None and res <= self.accept_tol:
                self.loose_steps += 1
                log.warning("step %d: %s; accepted at residual %.2e <= accept_tol %.2e",
                            self.step + 1, stall, res, self.accept_tol)
                return u, stress, tangent, fint, fext, iterations, residuals
            raise ConvergenceError(stall, residual=res)

    def _collapses(self, dstrain, stress):
        """Points whose ``stress`` after ``dstrain`` from the committed state has collapsed (see
        the class docstring), and their jumps as fractions of their committed pressures."""
        pred = np.einsum("pij,pj->pi", self.tangent, dstrain)
        p0 = -0.5 * (self.stress[:, 0] + self.stress[:, 1])
        off = np.linalg.norm(stress - self.stress - pred, axis=1)
        where = np.flatnonzero((p0 > 0) & (off > self.collapse_jump * p0) & (off > np.linalg.norm(pred, axis=1)))
        return where, off[where] / p0[where]

    def _advance(self):
        """Run the current load step to its end (with cutbacks); commits every sub-step."""
        end = (self.step + 1) * self._unit
        while self.pos < end:
            inc = min(2 ** (self.max_cutbacks - self.level), end - self.pos)
            try:
                u, stress, tangent, fint, fext, its, res = self._increment(self.pos + inc)
            except ConvergenceError as exc:
                self._step_cut += 1
                self.level += 1
                self._run_at_level = 0
                if self.level > self.max_cutbacks:
                    raise ConvergenceError(
                        f"load step {self.step + 1} of {self.steps} failed even after "
                        f"{self.max_cutbacks} cutbacks (sub-step 1/{self._unit} of a step) at "
                        f"λ = {self.pos / self._den:.6g}: {exc}. Use more --steps, a larger "
                        "max_cutbacks (a stopped run resumes with one: --resume --max-cutbacks N), "
                        "or check the point laws.",
                        residual=exc.residual, state={"step": self.step + 1, "lam": self.pos / self._den},
                    ) from exc
                log.warning("step %d: %s; cutting back to 1/%d of a step", self.step + 1, exc, 2 ** self.level)
                continue
            self.points.commit()
            self.u, self.stress, self.tangent, self.fint = u, stress, tangent, fint
            self.pos += inc
            self._step_iters += its
            self._step_res += res
            self._step_sub += 1
            if self.grow_after is not None and self.level > 0:
                self._run_at_level += 1
                if self._run_at_level >= self.grow_after and self.pos % (2 * inc) == 0:
                    self.level -= 1
                    self._run_at_level = 0
                    self.regrown_substeps += 1
                    log.info("step %d: %d sub-steps converged in a row; growing back to 1/%d of a step",
                             self.step + 1, self.grow_after, 2 ** self.level)
            if self.pos < end:
                self._save_checkpoint()
        self.step += 1
        self.level = 0
        self._run_at_level = 0

    def _record(self):
        m = self.model
        lam = self.pos / self._den
        tangent = np.array(self.tangent, float)
        rec = StepRecord(
            step=self.step, lam=lam, u=self.u.copy(), strain=m.strain(self.u), stress=self.stress.copy(),
            tangent=tangent, ellipticity=ellipticity(tangent), no_stiffness=no_stiffness(tangent),
            reactions=self.fint - m.external_force(lam), fields=self.points.fields(),
            iterations=self._step_iters, residuals=list(self._step_res), substeps=self._step_sub,
            cutbacks=self._step_cut, wall_time=self._wall(), collapsed_points=tuple(sorted(self._step_collapsed)),
        )
        if rec.no_stiffness.any():
            where = np.flatnonzero(rec.no_stiffness)
            log.warning("step %d: %d Gauss point(s) without stiffness (zero tangent: point(s) %s): their "
                        "laws carry no stress increment (a GEM cell whose grains have all come apart); "
                        "the macro equilibrium there rests on the points around them", self.step, len(where),
                        ", ".join(map(str, where[:10])) + (" ..." if len(where) > 10 else ""))
        self._step_iters, self._step_res, self._step_sub, self._step_cut = 0, [], 0, 0
        self._step_collapsed = set()
        for o in self.observers:
            o.record(self, rec)
        self.records.append(self._summary(rec))
        return rec

    # ------------------------------------------------------------------ driver
    def run(self, resume_from=None):
        """Run all load steps (from a loaded checkpoint ``resume_from`` if given).

        Returns the list of per-step summaries (dicts: step, lam, iterations, residuals,
        substeps, cutbacks, wall_time, no_stiffness_points: the Gauss points whose committed
        tangent is zero, :func:`no_stiffness`, logged as warnings), step 0 being the initial
        state.
        """
        self._t0 = time.perf_counter()
        self.resumed = resume_from is not None
        if resume_from is None:
            self._initial_state()
            for o in self.observers:
                o.start(self, None)
            self._record()
            self._save_checkpoint()
        else:
            saved = resume_from.get("config", {})
            self._restore(resume_from["solver"], saved)
            changed = {k: [saved.get(k), self.config.get(k)] for k in RESUME_BUDGETS
                       if saved.get(k) != self.config.get(k)}
            if changed:
                log.warning("resumed at step %d (λ = %.6g) with other budgets: %s", self.step, self.pos / self._den,
                            ", ".join(f"{k} {a!r} -> {b!r}" for k, (a, b) in changed.items()))
                self.budget_changes.append({"step": self.step, "lam": self.pos / self._den, "changed": changed})
            states = resume_from.get("observers", {})
            for o in self.observers:
                o.start(self, states.get(o.name))
        if self.progress is not None:
            self.progress(self.step, self.steps, self.records[-1])
        while self.step < self.steps:
            self._advance()
            self._record()
            self._save_checkpoint()
            if self.progress is not None:
                self.progress(self.step, self.steps, self.records[-1])
        for o in self.observers:
            o.finish(self)
        return self.records

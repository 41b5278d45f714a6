"""Quasi-static granular element method (GEM) for periodic cells: the Python API of the C++ core.

:class:`GemCell` brings a :class:`~yade_fe2.cell.Cell` to *static* equilibrium under a macro
strain increment (or a mix of strain and stress targets) and returns the average stress and the
exact homogenized tangent, the static condensation of the fluctuation degrees of freedom at the
converged state with the current stick / slip status:
``C = dΣ/dE = Ce - Cs K⁻¹ B`` (Voigt, engineering shear; see ``src/gem_cell.hpp``). ``K⁻¹ B``
is solved by iterative refinement, to the round-off of a direct solve, on the factorization
of Newton's last iteration (or of the step's previous trial) where that converges within a few
refinements, else on a factorization of the converged state (the 400-grain trials of
``validation/bench_fe2.py``'s cells, replayed: 12–18 % faster before the peak, 10 % over 2 % axial
strain).

Each step starts from the committed state, so a trial step can be repeated with another
increment (as FE² Newton iterations do) until :meth:`GemCell.commit` accepts it; a repeated
trial starts from the last converged one, corrected by its ``dU/dE`` (``options.predictor``),
and finds the same equilibrium in fewer iterations. Equilibrium is
found by Newton's method on the exact Jacobian (a sparse LU of 3 × 3 blocks without pivoting
between them, KLU with partial pivoting where that breaks down: ``src/sparse_lu.hpp``) with a
line search (grains and stress-driven
strains together); where it stalls (force chains buckling, grains rolling off, contacts cycling
between stick and slip), an explicit damped relaxation (FIRE, one force evaluation per step,
``relaxation_steps`` counts them) restarts from Newton's predicted start and hands over to
Newton near equilibrium; where that fails too, pseudo-transient continuation goes on:
iterations ``(K + M/τ) d = F`` that begin as implicit Euler of overdamped dynamics (which settle
in a *stable* state) and turn into Newton's method as the pseudo time step τ grows with the
falling residual (``damped_iterations`` counts them). Where the continuation fails too (a
collapse: the single return mapping of every contact from the committed state does no
dissipative work along a path, so no damped path settles under it), a *dissipative* relaxation
from the same start, whose friction works step by step as in DEM, settles the cell in its next
stable state and Newton finishes (``dissipative_steps`` counts its steps; by default the
continuation from the committed state is tried before it, and an FE² Newton iteration's
trial goes down the whole cascade again: ``restart_first`` and ``path_first`` change that).
In Newton and the continuation, a grain whose contacts all slide (no rotational stiffness: the linear step would spin it without bound)
takes the exact root of its moment as its rotation step. A step that does not converge is cut in
halves (up to ``options.max_cuts`` times); one that still fails raises
:class:`~yade_fe2.errors.ConvergenceError` carrying the committed cell and the residual: an
unconverged stress is never returned.

Candidate pairs come from YADE's periodic collider (:mod:`yade_fe2.collider`) and are refreshed
only when grains have moved further than the margin allows.
"""
from __future__ import annotations

import copy
import math
from dataclasses import dataclass, field, fields

import numpy as np

from . import _core
from .cell import Cell, Contacts
from .collider import canonical, candidate_pairs, direct_pairs
from .errors import ConvergenceError, InputError


@dataclass
class SolverOptions:
    """Settings of the GEM solver.

    Parameters
    ----------
    tol : float
        Equilibrium tolerance: max unbalanced force (and moment / radius) over the mean contact
        force, and the relative error of stress targets.
    max_iter : int
        Iterations (Newton and pseudo-transient) of one solve before the step is cut.
    newton_iter : int
        Newton iterations of one solve before the relaxation and the continuation take over (3,
        chosen before the relaxation existed: on the 200-grain biaxial to 10 %, seeds 1–3, 5.9,
        6.2, 7.0 s against 7.0, 8.6, 8.4 s with 5, and 20.1 s against 22.2 s on a serial 2 × 2
        FE² run of 400-grain cells; 2 and 4 were slower. With the relaxation, 1 and 2 are within
        the noise of 3 on that FE² run). Newton goes on past them while each iteration cuts
        the residual tenfold (it is converging; the relaxation would restart from its start):
        on the second macro iteration of the 400-grain cells of ``validation/bench_fe2.py``, 5
        Newton iterations in all, where it took 3, then 109 relaxation steps, then 1 more.
    relax_steps : int
        Explicit relaxation steps where Newton's first iterations fail: FIRE damped dynamics
        (one force evaluation per step, no factorization) from Newton's start to
        ``relax_tol``, then Newton again, before the continuation; 0 turns it off. It stops
        early after 300 steps that do not halve the residual (a slow rearrangement, which the
        continuation crosses in fewer steps). On a serial 2 × 2 FE² run of 400-grain cells,
        6 steps: 11.3 s against 20.5 s without it (16.3 against 47.0 ms per cell solve, the
        same deviator to 1e-5); 200-grain biaxial to 10 %, seeds 1–3: 4.6, 4.2, 3.6 s against
        5.3, 6.4, 5.6 s.
    relax_tol : float
        Relative unbalanced force (and stress error) at which the relaxation hands over to
        Newton.
    path_steps : int
        Steps of the dissipative relaxation where the continuation fails (0 turns it off). It
        runs to ``tol`` itself (no stall stop), then Newton and the continuation finish if it
        has not got there. Its equilibria depend on the relaxation's path, so it is kept for where no
        other path converges: used first, it made the 200-grain biaxial (seeds 1–3) 30 %
        faster but moved its pre-peak curve 0.5–0.9 % off YADE DEM at I = 2.5e-5 (0.2 % with
        the return mapping from the committed state), and FE² Newton stagnated at 1e-6 on the
        path-to-path scatter of the cells. A cut step's solves get more (see ``max_cuts``).
    max_cuts : int
        How many times a failing step may be halved (``2**max_cuts`` substeps at most). After
        ``k`` cuts a solve may take ``2**min(k, 4)`` times ``max_iter`` iterations and
        ``path_steps`` dissipative steps.
    margin : float
        Candidate margin as a fraction of the mean grain diameter: every pair closer than this is
        a candidate; candidates are refreshed once grains may have closed it.
    max_margin : float
        Largest margin (mean diameters) a refresh may widen it to when grains move far in one
        solve (a collapse past the peak); a solve that needs more fails, converged or not (its
        contacts would not all be known), and the step is cut.
    max_increment : float
        Largest strain-driven component of a step's strain increment the cell takes; a larger
        one is refused at once with :class:`~yade_fe2.errors.ConvergenceError` (a small-strain
        cell cannot answer it; in FE² it comes from a diverging macro iterate, and the macro step
        is cut back). On the 8 × 16 run of ``validation/mesh_study.py`` (50-grain cells), a
        diverging iterate asked cells for increments of 2–11; they took up to 281 s each,
        refreshing ever wider candidate sets, and some "converged" with their grains apart.
    regularization : float
        Diagonal added to the cell stiffness, relative to ``kn`` (rattlers, rigid translation).
    reuse_iter : int
        Iterations of a repeated trial (the predictor's case 1) on the factorization of the last
        converged trial of the step, before any factorization of its own; they go on while each
        cuts the residual at least fourfold, else the trial starts again as usual (0 turns them
        off). The stiffness pattern and factorization are kept between the trials of a step
        (not across commits, copies or saved states, so results never depend on them beyond
        round-off). On the 400-grain cells of ``validation/bench_fe2.py``'s smooth biaxial
        (a point's 16 trials of 5 steps, replayed 20 times): 4.85 s against 5.4 s with 0.
    relax_first : bool
        A step's first trial skips Newton's first iterations and starts with the relaxation
        where the last step's first trial needed it (30 relaxation steps or more): the
        relaxation restarts from Newton's start, so where Newton fails the result is the same
        and its factorizations are saved. A cell that no longer needs it (a relaxation of
        fewer steps) tries Newton first again at its next step. On the 400-grain cells of
        ``validation/bench_fe2.py`` (a point's trials replayed): first trials 22–36 ms against
        40–60 ms, the same equilibria.
    predictor : int
        Where Newton (and, if it stalls, the continuation) starts: 0 the affine state; 1 the
        last converged trial of the same step corrected by its ``dU/dE`` for the change of
        increment, when that change is at most half the increment (FE² Newton iterations), else
        the affine state; 2 (default) as 1, but a step's first trial starts from the committed
        ``dU/dE`` times the increment (with the continuation starting there too, the cell
        solves of ``validation/bench_fe2.py --quick`` took 92 ms against 1134 ms with 1 and the
        continuation from the committed state, measured once in development; post-peak
        element-test paths differ).
    restart_first : bool
        Where the continuation from Newton's start fails, the continuation from the committed
        state (a start on the far side of an instability) runs before the dissipative
        relaxation (True, the default, with which every study ran), or only where that fails
        too (False). On the whole path of ``validation/bench_fe2.py`` (four 400-grain cells,
        100 steps to 10 %), 215 of 2976 trials reached the dissipative relaxation, each after
        both continuations had failed (398 iterations, 57 % of the cell time), and the
        continuation from the committed state succeeded in 13 of the 228 trials that tried it.
        False: 310 s against 461 s for the path (run side by side, one process each), 594
        against 680 macro iterations, the same curve to the peak within 0.2 % (q at the peak
        140.02 against 139.87 kPa), a different one past it. The 200-grain biaxial to 10 %,
        seeds 1–3: 1960, 1889, 1441 iterations against 2845, 2599, 3010, the same curve to
        the last bit up to 3.0, 7.1 and 3.8 % axial strain (seed 1's peak at 4 %: σ1/σ3 2.5803
        against 2.5905).
    path_first : bool
        A repeated trial (an FE² Newton iteration) starts with the dissipative relaxation where
        the trial before it ended there (default False, as every study ran): a nearby increment
        from a nearby start collapses alike (134 of the 196 trials after such a trial did, on
        the path above). The relaxation restarts from the same start either way, so where the
        continuation would have failed again the result is the same to the last bit (the
        collapse cells of ``tests/test_gem.py``). With ``restart_first=False`` on that path:
        241 s (−48 % against the defaults), 737 macro iterations (more: the cells' response
        moves with the iterates), q at the peak 140.11 kPa.
    """

    tol: float = 1e-8
    max_iter: int = 200
    newton_iter: int = 3
    relax_steps: int = 3000
    relax_tol: float = 1e-4
    path_steps: int = 20000
    max_cuts: int = 8
    margin: float = 0.25
    max_margin: float = 3.0
    max_increment: float = 0.5
    regularization: float = 1e-10
    reuse_iter: int = 4
    relax_first: bool = True
    predictor: int = 2
    restart_first: bool = True
    path_first: bool = False

    def __post_init__(self):
        if not (0 < self.tol < 1):
            raise InputError(f"tolerance must be in (0, 1), got {self.tol!r}")
        if self.max_iter < 1 or self.newton_iter < 0 or self.max_cuts < 0 or self.reuse_iter < 0:
            raise InputError("max_iter must be >= 1, newton_iter, reuse_iter and max_cuts >= 0")
        if not self.margin > 0:
            raise InputError(f"margin must be > 0 (a fraction of the mean diameter), got {self.margin!r}")
        if self.relax_steps < 0 or self.path_steps < 0 or not (0 < self.relax_tol < 1):
            raise InputError(f"relax_steps and path_steps must be >= 0 and relax_tol in (0, 1), got "
                             f"{self.relax_steps!r}, {self.path_steps!r} and {self.relax_tol!r}")
        if self.predictor not in (0, 1, 2):
            raise InputError(f"predictor must be 0, 1 or 2, got {self.predictor!r}")
        if not self.max_margin >= self.margin:
            raise InputError(f"max_margin must be >= margin, got {self.max_margin!r}")
        if not self.max_increment > 0:
            raise InputError(f"max_increment must be > 0 (a strain), got {self.max_increment!r}")

    @classmethod
    def parse(cls, items):
        """``KEY=VALUE`` strings (a command line's) as a dict of typed option values, e.g.
        ``["restart_first=false", "max_iter=100"]`` -> ``{"restart_first": False, "max_iter": 100}``."""
        kinds = {f.name: f.type for f in fields(cls)}
        out = {}
        for item in items or ():
            key, sep, text = str(item).partition("=")
            key = key.strip().replace("-", "_")
            if not sep or key not in kinds:
                raise InputError(f"cell option {item!r}: give KEY=VALUE with KEY one of {', '.join(kinds)}")
            kind, text = kinds[key], text.strip()
            try:
                if kind in ("bool", bool):
                    if text.lower() not in ("1", "0", "true", "false", "yes", "no"):
                        raise ValueError
                    out[key] = text.lower() in ("1", "true", "yes")
                else:
                    out[key] = (int if kind in ("int", int) else float)(text)
            except ValueError:
                raise InputError(f"cell option {key}: {text!r} is not a valid {kind} value") from None
        cls(**out)  # the options' own checks
        return out

    def core(self):
        o = _core.SolveOptions()
        o.tol, o.max_iter, o.regularization = self.tol, self.max_iter, self.regularization
        o.newton_iter, o.predictor, o.reuse_iter = self.newton_iter, int(self.predictor), int(self.reuse_iter)
        o.relax_first, o.restart_first = bool(self.relax_first), bool(self.restart_first)
        o.path_first = bool(self.path_first)
        o.relax_steps, o.relax_tol, o.path_steps = self.relax_steps, self.relax_tol, self.path_steps
        return o


@dataclass
class StepResult:
    """Outcome of one (possibly substepped) GEM step.

    Attributes
    ----------
    stress : (3,) array
        Cell stress after the step [Pa] (Voigt, tension positive).
    tangent : (3, 3) array
        Homogenized tangent ``dΣ/dE`` at the final state [Pa] (Voigt, engineering shear).
    strain_increment : (3,) array
        Macro strain increment of the step (stress-driven components solved for).
    iterations, damped_iterations : int
        Equilibrium iterations (one sparse factorization each) in all substeps, and how many of
        them were pseudo-transient continuation (where Newton's method stalled).
    reused_iterations : int
        Iterations on the factorization of the step's last converged trial (a repeated trial,
        see ``SolverOptions.reuse_iter``), not counted in ``iterations``.
    relaxation_steps, dissipative_steps : int
        Explicit relaxation steps (one force evaluation each, no factorization) in all substeps,
        and how many of them were dissipative (a collapse, where the continuation failed).
    residual : float
        Final relative unbalanced force.
    substeps, refreshes : int
        Substeps taken and candidate refreshes made by YADE.
    n_contacts, n_sliding : int
        Load-bearing and sliding contacts at the final state.
    """

    stress: np.ndarray
    tangent: np.ndarray
    strain_increment: np.ndarray
    iterations: int = 0
    reused_iterations: int = 0
    damped_iterations: int = 0
    relaxation_steps: int = 0
    dissipative_steps: int = 0
    residual: float = 0.0
    substeps: int = 1
    refreshes: int = 0
    n_contacts: int = 0
    n_sliding: int = 0
    messages: list = field(default_factory=list)


def _core_cell(cell: Cell):
    m = cell.material
    law = _core.ContactLaw(m.kn, m.kt, m.tan_phi, m.cohesion)
    return _core.GemCell(cell.hsize, cell.centres, cell.radii, cell.rotations, law, m.thickness)


class GemCell:
    """A periodic cell solved to static equilibrium by GEM.

    Parameters
    ----------
    cell : Cell
        Initial state (grains, contacts with forces, material); it is copied.
    options : SolverOptions, optional
    """

    def __init__(self, cell: Cell, options: SolverOptions | None = None):
        self.options = options or SolverOptions()
        self._material = cell.material
        self._provenance = dict(cell.provenance)
        self._strain = cell.strain.copy()
        self._core = _core_cell(cell)
        c = cell.contacts
        i, j, s = canonical(c.i, c.j, c.shift)
        self._core.set_pairs(i, j, s, c.fn, c.ft, list(c.bonded), [True] * len(c))
        self._stress = None
        self._trial = None
        self.refreshes = 0
        self._refresh(self._core, self._base_margin())
        self._stress = self._evaluate_stress()

    # -- state --------------------------------------------------------------------------------
    @property
    def stress(self):
        """Committed cell stress (Voigt, Pa)."""
        return self._stress.copy()

    @property
    def strain(self):
        """Macro strain accumulated since the cell was made (Voigt)."""
        return self._strain.copy()

    @property
    def n_grains(self):
        return len(self._core.radii)

    def _base_margin(self):
        return self.options.margin * 2.0 * float(np.mean(self._core.radii))

    def _evaluate_stress(self):
        """Stress of the committed state (a zero step, equilibrium not required)."""
        probe = self._core.copy()
        opts = self.options.core()
        opts.max_iter = 0
        probe.solve(np.zeros(3), [False] * 3, np.zeros(3), opts)
        return np.array(probe.stress)

    def cell(self):
        """The committed state as a :class:`Cell` (contacts: the load-bearing pairs)."""
        core = self._core
        p = core.pairs()
        act = np.asarray(p["active"], bool)
        contacts = Contacts(p["i"][act], p["j"][act], p["shift"][act], p["fn"][act], p["ft"][act],
                            np.asarray(p["bonded"], bool)[act])
        return Cell(core.hsize, core.centres, core.radii, core.rotations, self._material, contacts,
                    self._strain, dict(self._provenance))

    def copy(self):
        """An independent copy (the same committed state, candidates and options)."""
        new = GemCell.__new__(GemCell)
        new.__dict__.update(self.__dict__)
        new._core = self._core.copy()
        new._trial = None
        return new

    def __getstate__(self):
        p = self._core.pairs()
        return {
            "cell": self.cell(), "options": self.options, "pairs": p, "margin": self._core.margin,
            "refreshes": self.refreshes, "stress": self._stress, "predictor": np.array(self._core.predictor),
            "relax_first": bool(self._core.relax_first),
            "motion": (np.array(self._core.motion_gradient), np.array(self._core.motion_fluctuation)),
        }

    def __setstate__(self, state):
        cell = state["cell"]
        self.options = state["options"]
        self._material, self._provenance = cell.material, cell.provenance
        self._strain = cell.strain
        self.refreshes, self._stress, self._trial = state["refreshes"], state["stress"], None
        self._core = _core_cell(cell)
        p = state["pairs"]
        self._core.set_pairs(p["i"], p["j"], p["shift"], p["fn"], p["ft"], p["bonded"], p["active"])
        self._core.set_margin(state["margin"])
        if "motion" in state:
            self._core.set_motion(*state["motion"])
        else:
            # A state saved before the motion since its candidates were made was kept: new
            # candidates at the committed positions, so that the margin covers what comes.
            self._refresh(self._core, self._base_margin())
        self._core.predictor = state["predictor"]
        self._core.relax_first = bool(state.get("relax_first", False))  # absent in older states

    # -- candidates ---------------------------------------------------------------------------
    def _refresh(self, core, margin):
        """Replace the candidates of ``core`` by YADE's, keeping every contact's state."""
        old = core.pairs()
        i, j, s = candidate_pairs(core.hsize, core.centres, core.radii, margin)
        keys_new = np.column_stack([i, j, s])
        keys_old = np.column_stack([old["i"], old["j"], old["shift"]])
        active = np.asarray(old["active"], bool)
        # Contacts in the committed state stay even if the collider missed them.
        keys = np.unique(np.vstack([keys_new, keys_old[active]]), axis=0)
        fn, ft = np.zeros(len(keys)), np.zeros(len(keys))
        bonded, act = np.zeros(len(keys), bool), np.zeros(len(keys), bool)
        if len(keys_old):
            idx, found = _find_pairs(keys, keys_old)
            found &= active | np.asarray(old["bonded"], bool)
            fn[idx[found]], ft[idx[found]] = old["fn"][found], old["ft"][found]
            bonded[idx[found]] = np.asarray(old["bonded"], bool)[found]
            act[idx[found]] = active[found]
        core.set_pairs(keys[:, 0], keys[:, 1], keys[:, 2:4], fn, ft, list(bonded), list(act))
        core.set_margin(margin)
        self.refreshes += 1

    # -- solving ------------------------------------------------------------------------------
    def _solve_once(self, core, de, mask, target, result, depth=0):
        """One solve from ``core``'s committed state, refreshing candidates if needed.

        A solve whose grains move beyond the largest margin fails only if the candidates were
        made at the committed state; otherwise the motion of earlier steps since they were made
        counts in it (27 % stretch on one FE² cell past the peak), and they are made again there.

        After ``depth`` step cuts the iteration budget and the dissipative relaxation's steps
        are ``2**depth`` times larger (at most 16 times): a cut that still fails usually starts
        from a state that must collapse to the next stable one, a long path whatever the
        increment. A cell creeping at its limit (a shear band's cell past the peak) is driven
        by forces that shrink with the increment, so a smaller one settles more slowly: with
        the relaxation's steps fixed, the 200-grain cell of ``tests/data/creep200.npz`` stalled
        at 7.6e-8 after 8 cuts in the 4 × 8 FE² biaxial study at σ3 = 0.2 MPa (starting from
        its step's predictor) and stopped the run at 4.85 % axial strain.
        """
        opts = self.options.core()
        opts.max_iter = self.options.max_iter * _cut_budget(depth)
        opts.path_steps = self.options.path_steps * _cut_budget(depth)
        max_margin = self.options.max_margin * 2.0 * float(np.mean(self._core.radii))
        opts.max_closing = max_margin
        for _ in range(6):
            rep = core.solve(de, mask, target, opts)
            result.iterations += rep.iterations
            result.reused_iterations += rep.reused_iterations
            result.damped_iterations += rep.damped_iterations
            result.relaxation_steps += rep.relaxation_steps
            result.dissipative_steps += rep.dissipative_steps
            result.residual = rep.residual
            bound = core.closing_bound
            if not rep.needs_refresh or (bound > max_margin and _fresh(core)):
                return rep
            self._refresh(core, min(max(self._base_margin(), 2.0 * bound), max_margin))
            result.refreshes += 1
        return rep

    def _advance(self, core, de, mask, t0, t1, depth, result, failed=None):
        """Solve ``de`` (stress targets from t0 to t1) on ``core``, halving on failure.

        ``failed`` is the report of a solve of this very step that already failed.
        """
        rep = failed or self._solve_once(core, de, mask, t1, result, depth)
        if rep.converged:
            result.strain_increment = result.strain_increment + np.array(core.strain_increment)
            return
        if depth >= self.options.max_cuts:
            hint = "reduce the strain increment or loosen the tolerance"
            budget = self.options.path_steps * _cut_budget(depth)
            if budget and rep.dissipative_steps >= budget:
                hint = (f"its dissipative relaxation used all its {budget} steps: a cell creeping "
                        f"at its limit settles more slowly under a smaller increment, so give it more "
                        f"(SolverOptions.path_steps, --cell-option path_steps=N) or {hint}")
            raise ConvergenceError(
                f"GEM cell did not reach equilibrium: {rep.message} (relative unbalanced force "
                f"{rep.residual:.3g}, stress residual {rep.stress_residual:.3g}) after "
                f"{depth} step cuts; {hint}",
                residual=rep.residual, state=self.cell(),
            )
        mid = 0.5 * (t0 + t1)
        result.substeps += 1
        self._advance(core, 0.5 * de, mask, t0, mid, depth + 1, result)
        core.commit()
        self._advance(core, 0.5 * de, mask, mid, t1, depth + 1, result)

    def trial(self, de, stress_mask=(False, False, False), target=None):
        """Solve a step from the committed state without committing it.

        Parameters
        ----------
        de : (3,) array
            Strain increment ``(dexx, deyy, dgxy)``; for stress-driven components an initial guess.
        stress_mask : 3 bools
            Components held at ``target`` stress instead of driven by ``de``.
        target : (3,) array, optional
            Stress targets [Pa] of the masked components (others ignored).

        Returns
        -------
        StepResult
        """
        de = np.asarray(de, float).reshape(3)
        mask = [bool(m) for m in stress_mask]
        target = np.zeros(3) if target is None else np.asarray(target, float).reshape(3)
        if not np.all(np.isfinite(de)) or not np.all(np.isfinite(target)):
            raise InputError("strain increments and stress targets must be finite numbers")
        driven = np.abs(de[~np.asarray(mask)])
        if driven.size and driven.max() > self.options.max_increment:
            raise ConvergenceError(
                f"GEM cell refused a strain increment {de.tolist()}: a component exceeds "
                f"SolverOptions.max_increment = {self.options.max_increment:g}, beyond what a small-strain cell "
                f"can take in one step (a diverging macro iterate, or too few load steps: use more steps)",
                residual=math.inf, state=self.cell())
        result = StepResult(np.zeros(3), np.zeros((3, 3)), np.zeros(3))
        core = self._core
        rep = self._solve_once(core, de, mask, target, result)
        if rep.converged:
            result.strain_increment = np.array(core.strain_increment)
        else:
            core = self._core.copy()
            t0 = np.where(mask, self._stress, target)
            self._advance(core, de, mask, t0, target, 0, result, failed=rep)
        status = np.asarray(core.status)
        result.stress = np.array(core.stress)
        result.tangent = np.array(core.tangent)
        result.n_contacts = int(np.count_nonzero(status))
        result.n_sliding = int(np.count_nonzero(status == 2))
        self._trial = (core, result)
        return result

    def commit(self):
        """Accept the last trial as the committed state."""
        if self._trial is None:
            raise RuntimeError("commit() needs a successful trial() first")
        core, result = self._trial
        core.commit()
        self._core = core
        self._strain = self._strain + result.strain_increment
        self._stress = result.stress.copy()
        self._trial = None

    def kept_trial(self):
        """The last trial, kept apart from the trials after it: :meth:`restore_trial` makes it
        the last trial again. A repeated trial starts from the one before it (``predictor``,
        the step's factorization), so solving the same increment again can land in another
        equilibrium past the peak; a kept trial is the same state to the last bit."""
        if self._trial is None:
            raise RuntimeError("kept_trial() needs a successful trial() first")
        core, result = self._trial
        return core.copy(), copy.deepcopy(result)

    def restore_trial(self, kept):
        """Make a trial kept by :meth:`kept_trial` the last trial (:meth:`commit` accepts it);
        ``kept`` stays usable."""
        core, result = kept
        self._trial = (core.copy(), copy.deepcopy(result))

    def step(self, de, stress_mask=(False, False, False), target=None):
        """:meth:`trial` then :meth:`commit`; returns the :class:`StepResult`."""
        result = self.trial(de, stress_mask, target)
        self.commit()
        return result

    # -- micro fields of the last trial -------------------------------------------------------
    def trial_fields(self):
        """Micro fields of the last trial state, for the paper's micro figures.

        Returns a dict with ``fluctuation`` (N, 3): fluctuation increments (dux, duy, r dθ) of the
        step, ``status`` (M,) (0 open, 1 stick, 2 slip), ``fn``, ``ft`` (M,) trial forces, and the
        candidate pairs ``i``, ``j``, ``shift``.
        """
        if self._trial is None:
            raise RuntimeError("trial_fields() needs a trial() first")
        core = self._trial[0]
        p = core.pairs()
        return {
            "fluctuation": np.array(core.fluctuation).reshape(-1, 3), "status": np.array(core.status),
            "fn": np.array(core.trial_fn), "ft": np.array(core.trial_ft),
            "i": p["i"], "j": p["j"], "shift": p["shift"],
        }


def _cut_budget(depth):
    """How many times its base budget of iterations and dissipative steps a solve gets after
    ``depth`` step cuts (see :meth:`GemCell._solve_once`)."""
    return 2 ** min(depth, 4)


def _fresh(core):
    """Whether the candidates of ``core`` were made at its committed state (no motion since)."""
    return np.array_equal(core.motion_gradient, np.eye(2)) and not np.any(core.motion_fluctuation)


def _find_pairs(keys, query):
    """Where the rows ``(i, j, sx, sy)`` of ``query`` are in ``keys`` (sorted unique rows, as
    ``np.unique(..., axis=0)`` gives): ``(idx, found)``, ``keys[idx[found]] == query[found]``."""
    keys = np.ascontiguousarray(keys, np.int64).reshape(-1, 4)
    query = np.ascontiguousarray(query, np.int64).reshape(-1, 4)
    view = lambda k: k.view([("", k.dtype)] * 4).ravel()
    idx = np.searchsorted(view(keys), view(query))
    found = idx < len(keys)
    found[found] = (keys[idx[found]] == query[found]).all(axis=1)
    return idx, found


def equilibrium_residual(cell: Cell):
    """Relative unbalanced force of a cell's stored contact forces (max over grains / mean force).

    An independent check of a cell file: sums the stored forces on every grain, in Python.
    """
    c = cell.contacts
    if not len(c):
        return 0.0
    l = cell.branch_vectors()
    n = l / np.linalg.norm(l, axis=1)[:, None]
    t = np.column_stack([-n[:, 1], n[:, 0]])
    f = c.fn[:, None] * n + c.ft[:, None] * t
    total = np.zeros((cell.n_grains, 3))
    np.add.at(total[:, :2], c.i, f)
    np.add.at(total[:, :2], c.j, -f)
    np.add.at(total[:, 2], c.i, c.ft)
    np.add.at(total[:, 2], c.j, c.ft)
    return float(np.abs(total).max() / np.mean(np.hypot(c.fn, c.ft)))


def unloaded_overlaps(cell: Cell, rtol: float = 1e-9):
    """Pairs of grains that overlap in ``cell`` but carry no contact in ``cell.contacts``.

    An independent check of a cell file (a direct search over image shifts, not the solver's
    candidates): at equilibrium every overlapping pair is a loaded contact, so a non-empty
    result means the state was solved without seeing those pairs. Overlaps below ``rtol`` times
    the sum of the radii (round-off of the recomputed positions) are not counted. Returns
    ``(i, j, shift)``.
    """
    H, x, r = cell.hsize, cell.centres, cell.radii
    i, j, s = direct_pairs(H, x, r, 0.0)
    reach = r[i] + r[j]
    overlap = np.linalg.norm(x[j] + s @ H.T - x[i], axis=1) < (1.0 - rtol) * reach
    i, j, s = i[overlap], j[overlap], s[overlap]
    c = cell.contacts
    loaded = np.unique(np.column_stack(canonical(c.i, c.j, c.shift)).reshape(-1, 4), axis=0)
    unseen = ~_find_pairs(loaded, np.column_stack([i, j, s]))[1]
    return i[unseen], j[unseen], s[unseen]


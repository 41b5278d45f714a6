"""The GEM cell as the material law of one FE² Gauss point (the point-law protocol of
:mod:`yade_fe2.fe2.laws`): strain increment in, stress and exact homogenized tangent out.
"""
from __future__ import annotations

import math

import numpy as np

from . import structure
from .cell import Cell
from .errors import InputError
from .gem import GemCell, SolverOptions


class GemLaw:
    """A periodic GEM cell behind the point-law protocol.

    Parameters
    ----------
    gem : GemCell
        The cell, in its initial (committed) state.
    """

    def __init__(self, gem: GemCell):
        self.gem = gem
        self.last = None
        self._kept = None

    @classmethod
    def consolidated(cls, cell: Cell, sigma3: float, steps: int = 0, options: SolverOptions | dict | None = None):
        """Bring ``cell`` to the isotropic stress ``-sigma3`` by GEM (stress-controlled) and
        wrap it as a point law.

        Parameters
        ----------
        cell : Cell
            A packed cell (e.g. from :func:`yade_fe2.packing.pack_cell`).
        sigma3 : float
            Confining pressure [Pa], compression positive.
        steps : int
            Consolidation steps; 0 chooses one step per 25 % change of pressure.
        options : SolverOptions or dict, optional
        """
        if not (np.isfinite(sigma3) and sigma3 > 0):
            raise InputError(f"the confining pressure sigma3 must be > 0 Pa, got {sigma3!r}")
        if isinstance(options, dict):
            options = SolverOptions(**options)
        gem = GemCell(cell, options)
        consolidate(gem, sigma3, steps)
        return cls(gem)

    @property
    def stress(self):
        """Committed stress (Voigt, Pa)."""
        return self.gem.stress

    @property
    def cell(self):
        """The committed cell (for micro output)."""
        return self.gem.cell()

    def trial(self, dstrain):
        """Stress and tangent after ``dstrain`` from the committed state (strain-driven)."""
        self.last = self.gem.trial(np.asarray(dstrain, float))
        return self.last.stress, self.last.tangent

    def commit(self):
        self.gem.commit()
        self._kept = None

    def keep(self):
        """Keep the last trial apart from later ones (:meth:`restore`)."""
        self._kept = (self.gem.kept_trial(), self.last)

    def restore(self):
        """Make the trial kept by :meth:`keep` the last one again, for :meth:`commit`."""
        kept = getattr(self, "_kept", None)
        if kept is None:
            raise RuntimeError("restore() needs a keep() after the last commit")
        self.gem.restore_trial(kept[0])
        self.last = kept[1]

    def __getstate__(self):
        """The law without its kept trial (not part of the state, and not picklable)."""
        return dict(self.__dict__, _kept=None)

    def fields(self):
        """Void ratio, coordination, sliding fraction, the number of load-bearing contacts (0:
        the cell has come apart), and the last trial's solver figures."""
        cell = self.gem.cell()
        out = {
            "void_ratio": structure.void_ratio(cell),
            "coordination": structure.coordination(cell),
            "sliding_fraction": structure.sliding_fraction(cell),
            "load_bearing_contacts": float(np.count_nonzero(structure.load_bearing(cell))),
        }
        if self.last is not None:
            out["gem_iterations"] = float(self.last.iterations)
            out["gem_residual"] = float(self.last.residual)
        return out


def consolidate(gem: GemCell, pressure: float, steps: int = 0):
    """Isotropic consolidation of a :class:`GemCell` to ``-pressure`` (stress-controlled).

    Returns the list of :class:`~yade_fe2.gem.StepResult` of the steps.
    """
    p_start = -0.5 * (gem.stress[0] + gem.stress[1])
    if steps <= 0:
        ratio = max(pressure, p_start) / max(min(pressure, p_start), 1e-300)
        steps = max(1, math.ceil(math.log(ratio) / math.log(1.25)))
    results = []
    for k in range(1, steps + 1):
        p = p_start + (pressure - p_start) * k / steps
        results.append(gem.step(np.zeros(3), (True, True, True), np.array([-p, -p, 0.0])))
    return results

"""A rigid strip footing pushed into a granular layer under a surcharge: a second ready FE² case,
built on the general :class:`~yade_fe2.fe2.model.Model` API as the biaxial test is (the peer,
YADE FEMxDEM, ships the same problem as ``footing.py``).

Half of the problem, by symmetry about the footing's axis: the layer is ``width × depth`` (x from
the axis, y up, the surface at ``y = depth``), the footing of half-width ``B`` covers
``0 ≤ x ≤ B`` of the surface and is pushed down by ``settlement · B``; the rest of the surface
carries the surcharge ``p0`` (a dead pressure, reference normals). The symmetry plane and the far
side are on rollers (``u_x = 0``), the base is fixed. The footing is rough (its nodes fixed
laterally) unless ``smooth``. The layer is weightless and its laws start at ``σ0 = -p0 I``, so
the initial state is in equilibrium with the surcharge and with a footing pressure ``p0``. The
mesh has ``nx × ny`` elements, a whole number of them across the footing (``round(nx B /
width)``, at least one), of equal size across the footing and across the rest.

Curve (``curve.csv``, the columns of :data:`COLUMNS`): the settlement ``s`` [m] and ``s/B``, the
mean footing pressure ``q = -P/B`` [Pa] (compression positive; P the vertical reaction of the
footing's nodes per thickness) and ``q/p0``, the volume-weighted means of the points'
coordination, sliding fraction and void ratio (NaN if the laws do not report them), Newton
``iterations``, the final ``residual`` and ``wall_time``. For a weightless frictional layer
plasticity gives the bearing capacity ``q/p0 = N_q`` (Prandtl; :func:`prandtl_nq`).
"""
from __future__ import annotations

import math
import os
from dataclasses import asdict, dataclass

import numpy as np
import skfem

from ..errors import InputError
from .biaxial import parse_mesh, resolve_factory
from .model import ELEMENTS, Model
from .runner import CurveObserver, case_summary, cell_points, run_case, split_case

__all__ = ["FootingCase", "footing_model", "FootingCurve", "run_footing", "prandtl_nq", "COLUMNS"]

#: Columns of the footing's ``curve.csv``.
COLUMNS = ("step", "settlement", "settlement_ratio", "footing_pressure", "pressure_ratio", "coordination",
           "sliding_fraction", "void_ratio", "iterations", "residual", "wall_time")


def prandtl_nq(phi_deg):
    """Prandtl's bearing capacity factor of a weightless, cohesionless layer under a surcharge:
    ``N_q = exp(π tan φ) tan²(45° + φ/2)`` (a strip footing, plane strain)."""
    phi = math.radians(phi_deg)
    return math.exp(math.pi * math.tan(phi)) * math.tan(math.pi / 4 + phi / 2) ** 2


@dataclass
class FootingCase:
    """Geometry, loading and discretisation of the footing problem (SI units)."""

    surcharge: float = 2.0e5
    settlement: float = 0.05
    steps: int = 20
    half_width: float = 0.01
    width: float = 0.06
    depth: float = 0.04
    mesh: tuple = (6, 4)
    element: str = "q4"
    smooth: bool = False

    def __post_init__(self):
        self.mesh = parse_mesh(self.mesh)
        if not (isinstance(self.surcharge, (int, float)) and math.isfinite(self.surcharge) and self.surcharge > 0):
            raise InputError(f"surcharge (and the cells' initial pressure) must be a positive number of Pa, "
                             f"got {self.surcharge!r}")
        if not (isinstance(self.settlement, (int, float)) and 0 < self.settlement < 1):
            raise InputError(f"settlement is relative to the footing's half-width B and must be in (0, 1), "
                             f"got {self.settlement!r}")
        if not (isinstance(self.steps, (int, np.integer)) and not isinstance(self.steps, bool) and self.steps >= 1):
            raise InputError(f"steps must be an integer >= 1, got {self.steps!r}")
        if self.element not in ELEMENTS:
            raise InputError(f"unknown element {self.element!r}; use one of {', '.join(ELEMENTS)}")
        for name in ("half_width", "width", "depth"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise InputError(f"{name} must be a positive length in m, got {v!r}")
        if not self.half_width < self.width:
            raise InputError(f"the footing's half-width ({self.half_width!r} m) must be less than the layer's "
                             f"half-width ({self.width!r} m)")
        if self.mesh[0] < 2:
            raise InputError(f"the mesh needs at least 2 elements across (one under the footing, one beside it), "
                             f"got {self.mesh[0]}")
        self.surcharge = float(self.surcharge)
        self.settlement = float(self.settlement)
        self.steps = int(self.steps)

    def x_nodes(self):
        """Node abscissae: ``nb`` equal elements across the footing, the rest equal beside it."""
        nx = self.mesh[0]
        nb = min(max(1, round(nx * self.half_width / self.width)), nx - 1)
        return np.concatenate([np.linspace(0.0, self.half_width, nb + 1),
                               np.linspace(self.half_width, self.width, nx - nb + 1)[1:]])


def footing_model(case):
    """The :class:`Model` of a :class:`FootingCase`, and the footing's vertical DOFs."""
    B, L, H = case.half_width, case.width, case.depth
    mesh = skfem.MeshQuad.init_tensor(case.x_nodes(), np.linspace(0.0, H, case.mesh[1] + 1))
    model = Model(mesh, case.element)
    tol = 1e-9 * max(L, H)
    surface = lambda x: np.abs(x[1] - H) < tol                # noqa: E731
    footing = lambda x: surface(x) & (x[0] < B)               # noqa: E731  (facet midpoints)
    model.fix(lambda x: np.abs(x[1]) < tol)                   # base
    model.fix(lambda x: (np.abs(x[0]) < tol) | (np.abs(x[0] - L) < tol), "x")  # symmetry plane, far side
    model.fix(footing, "y", value=-case.settlement * B)
    if not case.smooth:
        model.fix(footing, "x")
    model.add_traction(lambda x: surface(x) & (x[0] > B), pressure=case.surcharge)
    return model, model.dofs(footing, "y")


class FootingCurve(CurveObserver):
    """Observer writing the footing's ``curve.csv`` (see the module docstring)."""

    def __init__(self, path, model, case, footing_dofs):
        super().__init__(path, model, case, COLUMNS)
        self.footing = np.asarray(footing_dofs)

    def quantities(self, rec):
        c = self.case
        s = 0.0 - float(np.mean(rec.u[self.footing]))  # 0.0 - : no "-0.0" at the start
        q = -float(np.sum(rec.reactions[self.footing])) / self.model.thickness / c.half_width
        return {"settlement": s, "settlement_ratio": s / c.half_width, "footing_pressure": q,
                "pressure_ratio": q / c.surcharge}

    def plot(self, plt):
        """``curve.png``'s figure: the footing pressure over the surcharge against ``s/B``."""
        fig, ax = plt.subplots(figsize=(5, 4))
        ax.plot(100 * np.array([r["settlement_ratio"] for r in self.rows]),
                np.array([r["pressure_ratio"] for r in self.rows]), "o-", ms=2)
        ax.set_xlabel("settlement s / B [%] (B: the footing's half-width)")
        ax.set_ylabel("footing pressure / surcharge q / p0")
        ax.grid(True, alpha=0.3)
        return fig


def run_footing(out, case=None, *, law="elastic", factory=None, grains=200, seed=0, heterogeneous=False,
                friction_deg=25.0, save_cells="edge", cell_options=None, **kw):
    """Run the FE² footing problem and write its outputs to the folder ``out``.

    The outputs, the laws and the solver settings are those of
    :func:`~yade_fe2.fe2.biaxial.run_biaxial`; ``case`` is a :class:`FootingCase` (or its fields
    as keywords: ``surcharge``, ``settlement`` (s/B), ``steps``, ``half_width``, ``width``,
    ``depth``, ``mesh``, ``element``, ``smooth``), and GEM cells start at the surcharge's
    isotropic pressure. ``save_cells``: ``"edge"`` (the Gauss point nearest the footing's edge,
    half an element deep), ``"centre"`` (under the footing's centre), ``"none"`` or indices.

    Returns
    -------
    dict
        Summary (``peak_footing_pressure`` [Pa] and ``peak_pressure_ratio`` with
        ``settlement_ratio_at_peak``, ``final_pressure_ratio``, ``wall_time``,
        ``newton_iterations``, the solver's counts), or None on MPI ranks other than 0.
    """
    case, kw = split_case(FootingCase, case, kw)
    factory = resolve_factory(factory, law, case.surcharge, cell_options, grains=grains, seed=seed,
                              heterogeneous=heterogeneous, friction_deg=friction_deg)
    model, footing = footing_model(case)
    half_element = 0.5 * case.depth / case.mesh[1]
    named = {"edge": (case.half_width, case.depth - half_element), "centre": (0.0, case.depth - half_element)}
    cells = cell_points(model, named, save_cells)
    curve = FootingCurve(os.path.join(out, "curve.csv"), model, case, footing)
    done = run_case(out, model, factory, case.steps, curve, {"footing": asdict(case), "law": repr(factory)},
                    cells=cells, **kw)
    if done is None:
        return None
    rows = curve.rows
    k = int(np.argmax([r["footing_pressure"] for r in rows]))
    return {
        **case_summary(out, done, model, curve, cells, ("settlement_ratio", lambda r: r["settlement_ratio"])),
        "peak_footing_pressure": float(rows[k]["footing_pressure"]),
        "peak_pressure_ratio": float(rows[k]["pressure_ratio"]),
        "settlement_ratio_at_peak": float(rows[k]["settlement_ratio"]),
        "final_pressure_ratio": float(rows[-1]["pressure_ratio"]),
    }

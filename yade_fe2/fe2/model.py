"""Plane-strain small-strain macro model on a scikit-fem quadrilateral mesh.

The material enters only through per-Gauss-point arrays: stresses ``(n, 3)`` and tangents
``(n, 3, 3)`` (Voigt, engineering shear), produced by a :class:`~yade_fe2.fe2.points.PointSet`.
Gauss point ``p`` is quadrature point ``q`` of element ``e`` with ``p = e * nqp + q``. The
Newton solver of the load steps is :class:`yade_fe2.fe2.solver.Solver`.

Loads are applied in steps under a load factor ``λ`` running from 0 to 1: prescribed
displacements are ``λ · value``; tractions are *dead* (present from the start, in equilibrium
with the initial stress of the laws) or *proportional* (``λ · traction``). The mesh stays the
reference configuration (small strain); :meth:`Model.area` integrates ``det(I + ∇u)`` for the
area of the deformed mesh.
"""
from __future__ import annotations

import math

import numpy as np
from skfem import (Basis, BilinearForm, ElementQuad1, ElementQuad2, ElementQuadS2, ElementVector,
                   FacetBasis, LinearForm, MeshQuad, MeshQuad2)

from .. import _core
from ..errors import ConvergenceError, InputError

__all__ = ["Model", "ELEMENTS", "direct_solve", "norm", "voigt"]

#: element name -> (scikit-fem element class, quadrature order giving full Gauss integration)
ELEMENTS = {
    "q4": (ElementQuad1, 2),   # bilinear, 2×2 Gauss
    "q8": (ElementQuadS2, 4),  # serendipity, 3×3 Gauss
    "q9": (ElementQuad2, 4),   # Lagrange biquadratic, 3×3 Gauss
}


def direct_solve(A, b):
    """``A⁻¹ b`` for the condensed macro stiffness ``A`` (scipy.sparse) by SuiteSparse KLU
    (AMD ordering, partial pivoting), through the core's sparse LU. Not SciPy's SuperLU: that
    calls BLAS, whose OpenBLAS kernels differ by processor, so the same run took different
    macro paths on two machines (a 2 × 4 Q8 run of the toy law differs in the last bits at its
    first step between OpenBLAS's Haswell and Prescott kernels); KLU gives the same bits on
    every machine. Raises :class:`ConvergenceError` where ``A`` is numerically singular."""
    if A.shape[0] == 0:  # every degree of freedom prescribed
        return np.zeros(0)
    A = A.tocsc()
    A.sort_indices()
    try:
        x, _ = _core.sparse_lu_solve(A, np.asarray(b, float).reshape(-1, 1), block=False)
    except RuntimeError as exc:
        raise ConvergenceError(f"the tangent stiffness is singular ({exc})") from None
    return np.asarray(x).ravel()


def norm(x):
    """Euclidean norm of the array ``x`` by :func:`math.hypot`: the same bits on every machine
    (``np.linalg.norm`` of a vector is a BLAS dot product, whose kernel the processor picks)."""
    return math.hypot(*np.asarray(x, float).ravel())


def voigt(grad):
    """Voigt strain ``(ε_xx, ε_yy, γ_xy)`` of a displacement gradient ``grad[i][j] = ∂u_i/∂x_j``."""
    return (grad[0][0], grad[1][1], grad[0][1] + grad[1][0])


@LinearForm
def _internal_force(v, w):
    e = voigt(v.grad)
    s = w["stress"]
    return s[0] * e[0] + s[1] * e[1] + s[2] * e[2]


@BilinearForm
def _tangent_stiffness(u, v, w):
    eu = voigt(u.grad)
    ev = voigt(v.grad)
    C = w["tangent"]
    return sum(C[i][j] * eu[j] * ev[i] for i in range(3) for j in range(3))


@LinearForm
def _traction_load(v, w):
    t = w["traction"]
    return t[0] * v[0] + t[1] * v[1]


class Model:
    """A plane-strain, small-strain boundary value problem on a quadrilateral mesh.

    Parameters
    ----------
    mesh : skfem.MeshQuad or skfem.MeshQuad2
        The mesh, reference configuration [m].
    element : {"q4", "q8", "q9"}
        Bilinear, serendipity quadratic or biquadratic Lagrange displacement element; full
        Gauss integration (2×2 or 3×3).
    thickness : float
        Out-of-plane thickness [m]; forces and reactions are for this thickness
        (1: per metre).

    Examples
    --------
    >>> import numpy as np, skfem
    >>> m = Model(skfem.MeshQuad.init_tensor(np.linspace(0, 1, 3), np.linspace(0, 2, 5)))
    >>> m.n_points
    32
    >>> m.fix(lambda x: np.isclose(x[1], 0.0), "y")
    >>> m.add_traction(lambda x: np.isclose(x[0], 1.0), pressure=1e5)
    """

    def __init__(self, mesh, element="q4", thickness=1.0):
        if not isinstance(mesh, (MeshQuad, MeshQuad2)):
            raise InputError(f"the mesh must be a scikit-fem MeshQuad or MeshQuad2, got {type(mesh).__name__}")
        if element not in ELEMENTS:
            raise InputError(f"unknown element {element!r}; use one of {', '.join(ELEMENTS)}")
        if not (np.isfinite(thickness) and thickness > 0):
            raise InputError(f"thickness must be a positive number, got {thickness!r}")
        self.mesh = mesh
        self.element = element
        self.thickness = float(thickness)
        cls, self.intorder = ELEMENTS[element]
        self._elem = ElementVector(cls())
        self.basis = Basis(mesh, self._elem, intorder=self.intorder)
        self.n_elements = self.basis.nelems
        self.n_qp = self.basis.X.shape[1]
        self.n_points = self.n_elements * self.n_qp
        self.n_dofs = self.basis.N
        xy = np.asarray(self.basis.global_coordinates())  # (2, ne, nq)
        self.point_coords = xy.reshape(2, -1).T.copy()
        #: volume (area × thickness) represented by each Gauss point [m³]
        self.point_volumes = (self.basis.dx * self.thickness).reshape(-1).copy()
        self.point_elements = np.repeat(np.arange(self.n_elements), self.n_qp)
        self._dirichlet = {}
        self._dead = np.zeros(self.n_dofs)
        self._proportional = np.zeros(self.n_dofs)

    # ---------------------------------------------------------------- boundary conditions
    def facets(self, where):
        """Boundary facet indices: a callable ``x -> bool`` on facet midpoints, a name of
        ``mesh.boundaries`` or an array of facet indices."""
        if callable(where):
            f = self.mesh.facets_satisfying(where, boundaries_only=True)
        elif isinstance(where, str):
            if not self.mesh.boundaries or where not in self.mesh.boundaries:
                raise InputError(f"the mesh has no boundary named {where!r}")
            f = self.mesh.boundaries[where]
        else:
            f = np.asarray(where, int).reshape(-1)
        if len(f) == 0:
            raise InputError(f"no boundary facet matches {where!r}")
        return np.asarray(f)

    def dofs(self, where, component=None):
        """Displacement DOFs on the facets ``where`` (``component`` "x", "y" or None for both)."""
        view = self.basis.get_dofs(self.facets(where))
        return self._component(view, component)

    def dofs_near(self, point, component=None):
        """The DOFs of the mesh node nearest to ``point`` (x, y)."""
        locs = self.basis.doflocs
        nodal = self.basis.nodal_dofs  # (2, n_nodes)
        d = np.hypot(locs[0, nodal[0]] - point[0], locs[1, nodal[0]] - point[1])
        node = int(np.argmin(d))
        comp = {"x": [0], "y": [1], None: [0, 1]}
        if component not in comp:
            raise InputError(f"component must be 'x', 'y' or None, got {component!r}")
        return nodal[comp[component], node]

    @staticmethod
    def _component(view, component):
        if component is None:
            return np.asarray(view.all())
        names = {"x": "u^1", "y": "u^2"}
        if component not in names:
            raise InputError(f"component must be 'x', 'y' or None, got {component!r}")
        return np.asarray(view.all(names[component]))

    def fix(self, where, component=None, value=0.0):
        """Prescribe the displacement ``λ · value`` [m] of ``component`` on the facets ``where``
        (``where`` may also be an array of DOF indices wrapped as ``("dofs", array)``)."""
        if isinstance(where, tuple) and len(where) == 2 and where[0] == "dofs":
            dofs = np.asarray(where[1], int).reshape(-1)
        else:
            dofs = self.dofs(where, component)
        if not np.isfinite(value):
            raise InputError(f"prescribed displacement must be finite, got {value!r}")
        for d in dofs:
            self._dirichlet[int(d)] = float(value)

    def add_traction(self, where, traction=None, pressure=None, proportional=False):
        """Add a surface load on the facets ``where``.

        Give either ``traction`` (tx, ty) [Pa] or ``pressure`` p [Pa] (traction ``-p n`` with
        the reference outward normal: no follower effect); each may be a constant or a
        callable of the coordinates ``x`` (2, ...). A *dead* load (default) is present from
        the start; a ``proportional`` one is scaled by the load factor λ.
        """
        if (traction is None) == (pressure is None):
            raise InputError("give exactly one of traction=(tx, ty) or pressure=p")
        fb = FacetBasis(self.mesh, self._elem, facets=self.facets(where), intorder=self.intorder + 2)
        x = np.asarray(fb.global_coordinates())
        n = np.asarray(fb.normals)
        if pressure is not None:
            p = pressure(x) if callable(pressure) else float(pressure)
            if not np.all(np.isfinite(p)):
                raise InputError(f"pressure must be finite, got {pressure!r}")
            t = -p * n
        else:
            t = traction(x) if callable(traction) else np.asarray(traction, float).reshape(2, 1, 1) * np.ones_like(x)
            if not np.all(np.isfinite(t)):
                raise InputError(f"traction must be finite, got {traction!r}")
        f = _traction_load.assemble(fb, traction=np.asarray(t, float)) * self.thickness
        if proportional:
            self._proportional += f
        else:
            self._dead += f

    @property
    def dirichlet_dofs(self):
        """Sorted prescribed DOFs."""
        return np.array(sorted(self._dirichlet), int)

    @property
    def free_dofs(self):
        """DOFs that are not prescribed."""
        return np.setdiff1d(np.arange(self.n_dofs), self.dirichlet_dofs)

    def prescribed(self, lam):
        """``(dofs, values)``: the prescribed displacements at load factor ``lam``."""
        dofs = self.dirichlet_dofs
        return dofs, lam * np.array([self._dirichlet[d] for d in dofs], float)

    def external_force(self, lam):
        """External nodal forces at load factor ``lam`` [N]."""
        return self._dead + lam * self._proportional

    # ---------------------------------------------------------------- per-point operators
    def _qp(self, arr, shape):
        return np.ascontiguousarray(np.moveaxis(np.asarray(arr, float).reshape(self.n_elements, self.n_qp, *shape), (0, 1), (-2, -1)))

    def strain(self, u):
        """Voigt strain ``(n_points, 3)`` of the displacement ``u`` at the Gauss points."""
        g = self.basis.interpolate(np.asarray(u, float)).grad
        return np.stack([c.reshape(-1) for c in voigt(g)], axis=1)

    def internal_force(self, stress):
        """Nodal internal forces ``∫ Bᵀσ`` [N] of the per-point stresses ``(n_points, 3)``."""
        return _internal_force.assemble(self.basis, stress=self._qp(stress, (3,))) * self.thickness

    def stiffness(self, tangent):
        """Tangent stiffness ``∫ Bᵀ C B`` (sparse) of the per-point tangents ``(n_points, 3, 3)``."""
        return _tangent_stiffness.assemble(self.basis, tangent=self._qp(tangent, (3, 3))) * self.thickness

    def element_areas(self, u=None):
        """Areas of the (deformed, if ``u`` is given) elements, ``∫ det(I + ∇u)`` [m²]."""
        if u is None:
            return self.basis.dx.sum(axis=1)
        g = self.basis.interpolate(np.asarray(u, float)).grad
        det = (1 + g[0][0]) * (1 + g[1][1]) - g[0][1] * g[1][0]
        return (det * self.basis.dx).sum(axis=1)

    def area(self, u=None):
        """Area of the (deformed) mesh [m²]."""
        return float(self.element_areas(u).sum())

    def nearest_point(self, xy):
        """Index of the Gauss point nearest to ``xy``."""
        d = np.hypot(self.point_coords[:, 0] - xy[0], self.point_coords[:, 1] - xy[1])
        return int(np.argmin(d))

    def describe(self):
        """A JSON-friendly summary of the discretisation."""
        return {"element": self.element, "elements": self.n_elements, "points": self.n_points,
                "dofs": self.n_dofs, "thickness": self.thickness}

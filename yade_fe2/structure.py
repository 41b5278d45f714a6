"""Structure indices of a cell: void ratio, coordination, rattlers, fabric, Love–Weber stress.

All functions take a :class:`~yade_fe2.cell.Cell` and follow its conventions (forces on grain i
by grain j in the (n, t) frame, compression ``fn < 0``; Voigt ``(xx, yy, xy)``, tension
positive).

- A contact is *load-bearing* when it carries a compressive normal force ``fn < 0`` (or is a
  bonded contact with a non-zero force).
- A *rattler* is a grain with fewer than ``min_contacts`` (2) load-bearing contacts; removing it
  removes its contacts, which can make neighbours rattlers, so they are removed iteratively.
- Void ratio (2D): ``e = (A - A_s) / A_s`` with ``A_s = Σ π r²`` (overlaps neglected).

>>> import numpy as np
>>> from yade_fe2.cell import Cell, Contacts
>>> r = 1e-3  # one disk touching its images in a square cell of side 2r
>>> cell = Cell(hsize=np.eye(2) * 2 * r, centres=[[r, r]], radii=[r],
...             contacts=Contacts([0, 0], [0, 0], [[1, 0], [0, 1]], [-1.0, -1.0], [0.0, 0.0], [False, False]))
>>> round(void_ratio(cell), 6) == round(4 / np.pi - 1, 6), coordination(cell)
(True, 4.0)
"""
from __future__ import annotations

import math

import numpy as np

__all__ = [
    "void_ratio", "load_bearing", "rattlers", "coordination", "fabric_tensor", "fabric_ratio",
    "love_stress", "sum_of_outer", "sliding_fraction", "indices",
]


def void_ratio(cell):
    """2D void ratio ``(A - Σπr²) / Σπr²``."""
    solid = math.pi * float(np.sum(cell.radii**2))
    return (cell.area - solid) / solid


def load_bearing(cell):
    """Boolean mask of the load-bearing contacts (``fn < 0``, or bonded with a non-zero force)."""
    c = cell.contacts
    return (c.fn < 0) | (c.bonded & ((c.fn != 0) | (c.ft != 0)))


def rattlers(cell, min_contacts=2):
    """Boolean mask of the rattlers (grains left with < ``min_contacts`` load-bearing contacts
    after iterative removal)."""
    c = cell.contacts
    keep = load_bearing(cell)
    rattler = np.zeros(cell.n_grains, bool)
    while True:
        active = keep & ~rattler[c.i] & ~rattler[c.j]
        count = np.bincount(c.i[active], minlength=cell.n_grains) + np.bincount(c.j[active], minlength=cell.n_grains)
        new = ~rattler & (count < min_contacts)
        if not new.any():
            return rattler
        rattler |= new


def coordination(cell, exclude_rattlers=False, min_contacts=2):
    """Mean coordination number.

    ``exclude_rattlers=False``: ``2 M / N`` over every listed contact and grain.
    ``exclude_rattlers=True``: ``2 M' / N'`` over the load-bearing contacts between non-rattlers
    and the non-rattler grains (0 if every grain is a rattler).
    """
    if not exclude_rattlers:
        return 2.0 * len(cell.contacts) / cell.n_grains if cell.n_grains else 0.0
    c = cell.contacts
    rat = rattlers(cell, min_contacts)
    active = load_bearing(cell) & ~rat[c.i] & ~rat[c.j]
    n = int((~rat).sum())
    return 2.0 * int(active.sum()) / n if n else 0.0


def _normals(cell):
    l = cell.branch_vectors()
    return l / np.linalg.norm(l, axis=1)[:, None] if len(l) else np.zeros((0, 2))


def fabric_tensor(cell):
    """Contact-normal fabric ``mean n⊗n`` over the load-bearing contacts, a (2, 2) array
    (zeros if there is none); its trace is 1."""
    n = _normals(cell)[load_bearing(cell)]
    if len(n) == 0:
        return np.zeros((2, 2))
    return sum_of_outer(n, n) / len(n)


def fabric_ratio(cell):
    """Principal ratio (major/minor) of :func:`fabric_tensor`; ``inf`` if the minor is 0."""
    lo, hi = np.linalg.eigvalsh(fabric_tensor(cell))
    return float(hi / lo) if lo > 0 else math.inf


def love_stress(cell):
    """Love–Weber stress ``(1/(A t)) Σ f⊗l`` of the stored contact forces, Voigt ``(sxx, syy, sxy)``
    of its symmetric part [Pa]; ``f = fn n + ft t`` is the force on grain i, ``l`` its branch
    vector, ``A t`` the cell volume."""
    c = cell.contacts
    if len(c) == 0:
        return np.zeros(3)
    l = cell.branch_vectors()
    n = l / np.linalg.norm(l, axis=1)[:, None]
    t = np.column_stack([-n[:, 1], n[:, 0]])
    f = c.fn[:, None] * n + c.ft[:, None] * t
    s = sum_of_outer(f, l) / cell.volume
    return np.array([s[0, 0], s[1, 1], 0.5 * (s[0, 1] + s[1, 0])])


def sum_of_outer(a, b):
    """``Σ_k a_k ⊗ b_k`` of rows ``a`` (M, p) and ``b`` (M, q), added in row order: the same bits
    on every machine. ``a.T @ b`` is a BLAS product whose order of additions depends on the
    processor (OpenBLAS picks its kernel at run time): a stress target computed that way
    differed in its last bit between two machines, and the post-peak paths parted."""
    return np.add.accumulate(a[:, :, None] * b[:, None, :], axis=0)[-1]


def sliding_fraction(cell, rtol=1e-6):
    """Fraction of the load-bearing contacts at the Coulomb limit ``|ft| >= -fn tanφ + c``
    (cohesion c only for bonded contacts), to relative tolerance ``rtol``."""
    c = cell.contacts
    lb = load_bearing(cell)
    if not lb.any():
        return 0.0
    limit = -c.fn * cell.material.tan_phi + np.where(c.bonded, cell.material.cohesion, 0.0)
    at = np.abs(c.ft) >= (1.0 - rtol) * limit
    return float(np.count_nonzero(at & lb) / np.count_nonzero(lb))


def indices(cell, min_contacts=2):
    """All structure indices of a cell, as a JSON-friendly dict.

    Keys: ``N``, ``area`` [m²], ``void_ratio``, ``coordination`` (all contacts),
    ``coordination_no_rattlers``, ``n_rattlers``, ``n_contacts``, ``n_load_bearing``,
    ``fabric`` ([Fxx, Fyy, Fxy]), ``fabric_ratio``, ``sxx``, ``syy``, ``sxy`` [Pa],
    ``p`` = -(sxx+syy)/2 [Pa], ``sliding_fraction``.
    """
    s = love_stress(cell)
    f = fabric_tensor(cell)
    return {
        "N": int(cell.n_grains),
        "area": float(cell.area),
        "void_ratio": float(void_ratio(cell)),
        "coordination": float(coordination(cell)),
        "coordination_no_rattlers": float(coordination(cell, True, min_contacts)),
        "n_rattlers": int(rattlers(cell, min_contacts).sum()),
        "n_contacts": int(len(cell.contacts)),
        "n_load_bearing": int(load_bearing(cell).sum()),
        "fabric": [float(f[0, 0]), float(f[1, 1]), float(f[0, 1])],
        "fabric_ratio": float(fabric_ratio(cell)),
        "sxx": float(s[0]), "syy": float(s[1]), "sxy": float(s[2]),
        "p": float(-0.5 * (s[0] + s[1])),
        "sliding_fraction": float(sliding_fraction(cell)),
    }

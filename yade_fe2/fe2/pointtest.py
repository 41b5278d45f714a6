"""Element tests of a single point law (no mesh), to compare with homogeneous macro solutions."""
from __future__ import annotations


import numpy as np

from ..errors import ConvergenceError, InputError
from .model import norm

__all__ = ["drained_biaxial"]


def drained_biaxial(law, axial_strain, steps, tol=1e-12, max_iter=30):
    """Strain-controlled drained biaxial test of one point law.

    ``ε_yy`` is driven from 0 to ``-axial_strain`` (compression) in ``steps`` equal increments
    while the lateral stress ``σ_xx`` and the shear stress ``σ_xy`` are held at their initial
    values (mixed control, Newton on ``(ε_xx, γ_xy)`` with the law's tangent). The law is
    committed after every step, so pass a fresh one.

    Returns
    -------
    dict of arrays (``steps + 1`` rows, the initial state first)
        ``exx, eyy, gxy, sxx, syy, sxy`` and ``ev = 1 - det(I + ε)`` (the area change of a
        homogeneously strained rectangle, as measured on a macro mesh), ``iterations``.
    """
    if not (isinstance(steps, (int, np.integer)) and steps >= 1):
        raise InputError(f"steps must be an integer >= 1, got {steps!r}")
    if not (np.isfinite(axial_strain) and axial_strain > 0):
        raise InputError(f"axial_strain must be a positive number, got {axial_strain!r}")
    held = np.array(law.stress, float)[[0, 2]]
    strain = np.zeros(3)
    rows = [(strain.copy(), np.array(law.stress, float), 0)]
    deyy = -axial_strain / steps
    for k in range(1, steps + 1):
        d = np.array([0.0, deyy, 0.0])
        if k > 1:  # extrapolate the free components from the previous increment
            d[[0, 2]] = rows[-1][0][[0, 2]] - rows[-2][0][[0, 2]]
        for it in range(1, max_iter + 1):
            stress, tangent = law.trial(d)
            r = stress[[0, 2]] - held
            if norm(r) <= tol * max(norm(stress), 1e-300):
                break
            d[[0, 2]] -= np.linalg.solve(tangent[np.ix_([0, 2], [0, 2])], r)
        else:
            raise ConvergenceError(
                f"drained_biaxial: step {k} did not converge in {max_iter} iterations",
                residual=norm(r),
            )
        law.commit()
        strain = strain + d
        rows.append((strain.copy(), stress.copy(), it))
    e = np.array([r[0] for r in rows])
    s = np.array([r[1] for r in rows])
    det = (1 + e[:, 0]) * (1 + e[:, 1]) - 0.25 * e[:, 2] ** 2
    return {
        "exx": e[:, 0], "eyy": e[:, 1], "gxy": e[:, 2],
        "sxx": s[:, 0], "syy": s[:, 1], "sxy": s[:, 2],
        "ev": 1.0 - det, "iterations": np.array([r[2] for r in rows]),
    }

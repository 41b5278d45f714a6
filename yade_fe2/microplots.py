"""Micro figures of a cell between two saved states (the paper's Figs. 19–22).

From two cell files of the same cell (e.g. ``cells/point_P_step_A.npz`` and ``..._step_B.npz``
of an FE² run, or any two committed states), per step of ``B - A``:

- contact normal force chains of ``B`` (line width ∝ |fn|, compression only);
- grain velocities ``Δx`` (displacement per step, arrows) and angular velocities ``Δθ``
  (colour, counter-clockwise positive);
- fluctuation velocities: ``Δx`` minus the affine part ``ΔE x`` of the macro strain increment
  ``ΔE`` (the cells' ``strain`` difference), the periodic part that organises into slip layers
  near the peak.

Displacements are in m per step (the figures say so); periodic jumps of grains that crossed the
cell boundary are removed with the cell of ``B``.
"""
from __future__ import annotations

import numpy as np

from .cell import Cell
from .errors import InputError


def strain_matrix(voigt):
    """Small-strain tensor of a Voigt vector ``(exx, eyy, gxy)`` (engineering shear)."""
    exx, eyy, gxy = np.asarray(voigt, float)
    return np.array([[exx, 0.5 * gxy], [0.5 * gxy, eyy]])


def grain_motion(a: Cell, b: Cell):
    """Displacements ``(N, 2)``, rotations ``(N,)`` and fluctuation displacements ``(N, 2)``
    of the grains from state ``a`` to state ``b`` of the same cell."""
    if a.n_grains != b.n_grains or not np.allclose(a.radii, b.radii):
        raise InputError("the two cell files hold different grains: give two states of the same cell")
    d = b.centres - a.centres
    hinv = np.linalg.inv(b.hsize)
    d -= (np.rint(d @ hinv.T)) @ b.hsize.T  # periodic jumps
    de = strain_matrix(np.asarray(b.strain) - np.asarray(a.strain))
    fluct = d - a.centres @ de.T
    return d, b.rotations - a.rotations, fluct


def held_grains(cell: Cell):
    """Grains with at least two compressive contacts (mask, (N,)): the rotation of the others
    is not determined by equilibrium (a rattler, or a grain that can roll on one contact)."""
    c = cell.contacts
    comp = c.fn < 0
    count = np.bincount(c.i[comp], minlength=cell.n_grains) + np.bincount(c.j[comp], minlength=cell.n_grains)
    return count >= 2


def force_chains(ax, cell: Cell, width=4.0):
    """Draw the compressive contact normal forces of ``cell`` on ``ax`` (width ∝ |fn|)."""
    from matplotlib.collections import LineCollection

    c = cell.contacts
    comp = c.fn < 0
    if not comp.any():
        return
    xi = cell.centres[c.i[comp]]
    xj = cell.centres[c.j[comp]] + c.shift[comp] @ cell.hsize.T
    f = -c.fn[comp]
    segs = np.stack([xi, xj], axis=1)
    ax.add_collection(LineCollection(segs, linewidths=width * f / f.max(), colors="k"))
    # the periodic images of contacts that cross the boundary, drawn from grain j's side too
    out = np.any(c.shift[comp] != 0, axis=1)
    if out.any():
        segs2 = np.stack([xi[out] - (c.shift[comp][out] @ cell.hsize.T), cell.centres[c.j[comp][out]]], axis=1)
        ax.add_collection(LineCollection(segs2, linewidths=width * f[out] / f.max(), colors="k"))


def _frame(ax, cell, title):
    import matplotlib.patches as mpatches

    h = cell.hsize
    corners = np.array([[0, 0], h[:, 0], h[:, 0] + h[:, 1], h[:, 1], [0, 0]])
    ax.plot(corners[:, 0], corners[:, 1], color="0.5", lw=0.8)
    for x, r in zip(cell.centres, cell.radii):
        ax.add_patch(mpatches.Circle(x, r, fill=False, lw=0.3, color="0.6"))
    ax.set_aspect("equal")
    ax.set_title(title, fontsize=9)
    ax.set_xticks([])
    ax.set_yticks([])
    lo = np.minimum(corners.min(0), cell.centres.min(0)) - cell.radii.max()
    hi = np.maximum(corners.max(0), cell.centres.max(0)) + cell.radii.max()
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])


def plot_micro(a: Cell, b: Cell, path, steps=1, title=None):
    """Write the four micro panels of the change ``a -> b`` (over ``steps`` steps) to ``path``.

    Returns a dict of figures: mean |Δx| and |fluctuation| per step [m], mean |Δθ| per step
    [rad] of the grains held by two or more contacts (the others, grey in the figure, have an
    undetermined rotation), and the principal direction and anisotropy of the contact normal
    forces of ``b``.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if steps < 1:
        raise InputError(f"steps must be >= 1, got {steps!r}")
    d, rot, fl = (v / steps for v in grain_motion(a, b))
    fig, axes = plt.subplots(2, 2, figsize=(10, 10))
    _frame(axes[0, 0], b, "contact normal forces (width ∝ |fn|)")
    force_chains(axes[0, 0], b)
    _frame(axes[0, 1], b, "grain velocities [m/step]")
    axes[0, 1].quiver(a.centres[:, 0], a.centres[:, 1], d[:, 0], d[:, 1], angles="xy", color="C0")
    _frame(axes[1, 0], b, "angular velocities [rad/step], counter-clockwise +")
    held = held_grains(b)
    lim = max(np.abs(rot[held]).max() if held.any() else 0.0, 1e-30)
    size = (72 * 2 * b.radii / (b.hsize[0, 0] / 4.5)) ** 2 * 0.25
    sc = axes[1, 0].scatter(b.centres[held, 0], b.centres[held, 1], c=rot[held], cmap="coolwarm", vmin=-lim,
                            vmax=lim, s=size[held])
    axes[1, 0].scatter(b.centres[~held, 0], b.centres[~held, 1], c="0.85", s=size[~held])
    fig.colorbar(sc, ax=axes[1, 0], shrink=0.7)
    _frame(axes[1, 1], b, "fluctuation velocities [m/step]")
    axes[1, 1].quiver(a.centres[:, 0], a.centres[:, 1], fl[:, 0], fl[:, 1], angles="xy", color="C3")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    c = b.contacts
    comp = c.fn < 0
    l = b.branch_vectors()[comp]
    n = l / np.linalg.norm(l, axis=1)[:, None]
    w = -c.fn[comp]
    F = (n * w[:, None]).T @ n
    vals, vecs = np.linalg.eigh(F)
    major = vecs[:, -1]
    return {
        "mean_velocity": float(np.linalg.norm(d, axis=1).mean()),
        "mean_fluctuation": float(np.linalg.norm(fl, axis=1).mean()),
        "mean_angular_velocity": float(np.abs(rot[held]).mean()) if held.any() else 0.0,
        "force_chain_direction_deg": float(np.degrees(np.arctan2(major[1], major[0])) % 180.0),
        "force_anisotropy": float(vals[-1] / vals[0]) if vals[0] > 0 else float("inf"),
    }

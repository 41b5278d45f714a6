"""Candidate contact pairs of a periodic cell from YADE's periodic collider.

The GEM core evaluates exact gaps of candidate pairs at every iteration; candidates come from
YADE's :yref:`InsertionSortCollider` in a periodic cell, run once per refresh in a scene of its
own (``O.addScene``), so that a user's scene in a ``yade`` session is left untouched. A pair
whose surface gap is below ``margin`` is guaranteed to be a candidate: each bound is enlarged by
``margin/2`` (YADE's ``verletDist``).
"""
import numpy as np

from .yadeenv import import_yade

_SCENE = {}


def _collider_scene(O):
    """Id of this module's private YADE scene (created on first use)."""
    if "id" not in _SCENE:
        current = O.thisScene
        _SCENE["id"] = O.addScene()
        O.switchToScene(current)
    return _SCENE["id"]


def canonical(i, j, shift):
    """Orient pairs so that ``i < j`` (or ``i == j`` with a positive shift).

    Swapping the two grains negates the shift; the (n, t) force components are unchanged by the
    swap, because both the force and the frame change sign.
    """
    i, j, shift = np.asarray(i), np.asarray(j), np.asarray(shift).reshape(-1, 2)
    swap = (i > j) | ((i == j) & ((shift[:, 0] < 0) | ((shift[:, 0] == 0) & (shift[:, 1] < 0))))
    return np.where(swap, j, i), np.where(swap, i, j), np.where(swap[:, None], -shift, shift)


def candidate_pairs(hsize, centres, radii, margin):
    """Candidate pairs ``(i, j, shift)`` of disks in a periodic cell, found by YADE.

    Parameters
    ----------
    hsize : (2, 2) array
        Cell vectors as columns [m].
    centres : (N, 2) array
        Disk centres [m] (anywhere; YADE wraps them).
    radii : (N,) array
        Disk radii [m].
    margin : float
        Every pair with a surface gap below ``margin`` [m] is returned (others may be too).

    Returns
    -------
    i, j : (M,) int arrays
    shift : (M, 2) int array
        Image shift of j: branch vector ``centres[j] + hsize @ shift - centres[i]``.
        Sorted, canonical (see :func:`canonical`), without duplicates.
    """
    yade = import_yade()
    from yade import wrapper
    from yade.minieigenHP import Matrix3, Vector3

    O = yade.Omega()
    user_scene = O.thisScene
    O.switchToScene(_collider_scene(O))
    try:
        O.resetThisScene()
        O.periodic = True
        rmax = float(np.max(radii))
        lz = 8.0 * rmax + 4.0 * margin
        h = np.asarray(hsize, float)
        O.cell.hSize = Matrix3(h[0, 0], h[0, 1], 0, h[1, 0], h[1, 1], 0, 0, 0, lz)
        mat = wrapper.FrictMat()
        for (x, y), r in zip(np.asarray(centres, float), np.asarray(radii, float)):
            b = wrapper.Body()
            b.shape = wrapper.Sphere(radius=float(r))
            b.state.pos = Vector3(x, y, 0.5 * lz)
            b.material = mat
            b.bounded = True
            O.bodies.append(b)
        O.engines = [
            wrapper.InsertionSortCollider([wrapper.Bo1_Sphere_Aabb()], verletDist=0.5 * margin),
            wrapper.NewtonIntegrator(),
        ]
        O.dt = 1e-300
        O.step()
        rows = [(it.id1, it.id2, it.cellDist[0], it.cellDist[1]) for it in O.interactions.all(False)
                if it.cellDist[2] == 0]
        O.resetThisScene()
    finally:
        O.switchToScene(user_scene)
    if not rows:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 2), np.int64)
    a = np.array(rows, np.int64)
    i, j, shift = canonical(a[:, 0], a[:, 1], a[:, 2:4])
    keys = np.unique(np.column_stack([i, j, shift]), axis=0)
    return keys[:, 0], keys[:, 1], keys[:, 2:4]

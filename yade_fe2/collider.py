"""Candidate contact pairs of a periodic cell from YADE's periodic collider.

The GEM core evaluates exact gaps of candidate pairs at every iteration; candidates come from
YADE's :yref:`InsertionSortCollider` in a periodic cell, run once per refresh in a scene of its
own (``O.addScene``), so that a user's scene in a ``yade`` session is left untouched. A pair
whose surface gap is below ``margin`` is guaranteed to be a candidate: each bound is enlarged by
``margin/2`` (YADE's ``verletDist``). YADE's collider refuses a body whose bound spans over half
the cell (a small cell, a strongly distorted one, or a wide margin), and where the bound spans
the whole cell it aborts the process (an assertion in Debian's build); such a cell's candidates
are found by a direct search over the image shifts instead (:func:`direct_pairs`), which returns
the same set (:func:`fits_yade` decides).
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


def fits_yade(hsize, rmax, margin):
    """Whether YADE's periodic collider takes disks of radius up to ``rmax`` with the candidate
    margin ``margin`` in the cell ``hsize`` (its vectors as columns).

    YADE measures a bound against the length of the cell vector along its axis, in the cell's
    own (sheared) coordinates, where it widens a sphere's bound by ``(1/sin²θ - 1)/2`` of its
    size (θ: the angle between the cell vectors); it throws for a bound over half the cell and
    aborts for one of 0.99 of it. We call it only below 0.45 of the shortest cell vector, with
    the whole bound (disk and margin) widened: a cell that a macro Newton iterate has sheared
    to nearly parallel vectors (seen on the 8 × 16 mesh study: the vectors 13° apart, whose
    bounds YADE widened 9-fold) goes to the direct search.
    """
    h = np.asarray(hsize, float)
    lengths = np.linalg.norm(h, axis=0)
    sin2 = (np.linalg.det(h) / (lengths[0] * lengths[1])) ** 2
    if not sin2 > 0.0:
        return False
    widen = 1.0 + 0.5 * (1.0 / sin2 - 1.0)
    return (2.0 * float(rmax) + float(margin)) * widen < 0.45 * float(lengths.min())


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
    rmax = float(np.max(radii))
    if not fits_yade(hsize, rmax, margin):
        return direct_pairs(hsize, centres, radii, margin)
    yade = import_yade()
    from yade import wrapper
    from yade.minieigenHP import Matrix3, Vector3

    O = yade.Omega()
    user_scene = O.thisScene
    O.switchToScene(_collider_scene(O))
    try:
        O.resetThisScene()
        O.periodic = True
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
        try:
            O.step()
        except RuntimeError as exc:
            if "larger than half of the cell size" not in str(exc):
                raise
            return direct_pairs(hsize, centres, radii, margin)
        rows = [(it.id1, it.id2, it.cellDist[0], it.cellDist[1]) for it in O.interactions.all(False)
                if it.cellDist[2] == 0]
        O.resetThisScene()
    finally:
        O.switchToScene(user_scene)
    return _unique_pairs(rows)


def _unique_pairs(rows):
    """``(i, j, shift)`` of raw rows ``(i, j, sx, sy)``: canonical, sorted, without duplicates."""
    a = np.asarray(rows, np.int64).reshape(-1, 4)
    if len(a) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 2), np.int64)
    i, j, shift = canonical(a[:, 0], a[:, 1], a[:, 2:4])
    keys = np.unique(np.column_stack([i, j, shift]), axis=0)
    return keys[:, 0], keys[:, 1], keys[:, 2:4]


def direct_pairs(hsize, centres, radii, margin):
    """Candidate pairs as :func:`candidate_pairs`, by a direct search over every pair and every
    image shift that can bring two disks within ``margin`` (O(N²) per shift: for the cells
    YADE's collider refuses, which are small)."""
    h = np.asarray(hsize, float)
    x = np.asarray(centres, float)
    r = np.asarray(radii, float)
    hinv = np.linalg.inv(h)
    frac = x @ hinv.T
    # |x_j + H s - x_i| < reach needs |s_k| <= spread of the fractional coordinates + reach |row_k of H^-1|
    reach = 2.0 * float(r.max()) + margin
    nmax = np.ceil(np.ptp(frac, axis=0) + reach * np.linalg.norm(hinv, axis=1)).astype(int)
    ii, jj = np.triu_indices(len(r))
    found = []
    for sx in range(-nmax[0], nmax[0] + 1):
        for sy in range(-nmax[1], nmax[1] + 1):
            keep = (ii < jj) if sx == 0 and sy == 0 else np.ones(len(ii), bool)
            d = x[jj] + h @ np.array([sx, sy], float) - x[ii]
            close = keep & (np.hypot(d[:, 0], d[:, 1]) - r[ii] - r[jj] < margin)
            found.append(np.column_stack([ii[close], jj[close], np.full(close.sum(), sx), np.full(close.sum(), sy)]))
    return _unique_pairs(np.concatenate(found))

"""Candidate pairs: YADE's periodic collider against a direct search over image shifts."""
import os

import numpy as np

from yade_fe2 import collider
from yade_fe2.collider import candidate_pairs, direct_pairs


def close_pairs(hsize, centres, radii, margin, pairs):
    """The pairs of ``pairs`` whose surface gap is below ``margin``, as a set of tuples."""
    i, j, s = pairs
    d = centres[j] + s @ np.asarray(hsize).T - centres[i]
    gap = np.hypot(d[:, 0], d[:, 1]) - radii[i] - radii[j]
    keep = gap < margin
    return {tuple(row) for row in np.column_stack([i, j, s])[keep]}


def test_direct_search_finds_what_yade_finds(packed30):
    """On a packed cell (and on it sheared by 30 %), every pair within the margin that YADE's
    collider returns is found by the direct search, and the other way round."""
    c = packed30
    sheared = np.array([[1.0, 0.3], [0.0, 1.0]]) @ c.hsize
    for hsize, centres in ((c.hsize, c.centres), (sheared, c.centres @ np.array([[1.0, 0.0], [0.3, 1.0]]))):
        for margin in (1e-6, 0.1 * c.radii.mean()):
            yade = close_pairs(hsize, centres, c.radii, margin, candidate_pairs(hsize, centres, c.radii, margin))
            direct = close_pairs(hsize, centres, c.radii, margin, direct_pairs(hsize, centres, c.radii, margin))
            assert yade == direct and len(direct) > len(c.radii)


def test_cell_too_small_for_yade_gets_its_candidates_by_direct_search(packed30, monkeypatch):
    """A margin as wide as the cell makes YADE's collider refuse the cell ("body larger than
    half of the cell size", which stopped an FE² run on a 50-grain cell); the candidates then come
    from the direct search, every pair within the margin among them, grains touching their own
    images included."""
    c = packed30
    margin = abs(c.hsize[0, 0])
    calls = []
    monkeypatch.setattr(collider, "direct_pairs", lambda *a: calls.append(1) or direct_pairs(*a))
    pairs = candidate_pairs(c.hsize, c.centres, c.radii, margin)
    assert calls  # YADE refused the cell
    assert candidate_pairs(c.hsize, c.centres, c.radii, 1e-6) and len(calls) == 1  # a narrow margin: YADE
    found = close_pairs(c.hsize, c.centres, c.radii, margin, pairs)
    n = len(c.radii)
    assert len(found) > n * (n - 1) // 2  # far more pairs than grains, images included
    assert any(i == j for i, j, _, _ in found)
    assert found == close_pairs(c.hsize, c.centres, c.radii, margin, direct_pairs(c.hsize, c.centres, c.radii, margin))


def test_a_cell_sheared_flat_is_searched_directly_not_by_yade(monkeypatch):
    """The candidate search of a 50-grain cell that a diverging macro Newton iterate of the
    8 × 16 mesh study sheared to cell vectors 13° apart (tests/data/sheared_cell_call.npz, the
    arguments of that call): YADE widened the bounds past the whole cell and aborted the worker
    process. The search goes to the direct search instead, and every pair within the margin over
    a wide range of image shifts (a brute-force count) is among its candidates."""
    d = np.load(os.path.join(os.path.dirname(__file__), "data", "sheared_cell_call.npz"))
    hsize, centres, radii, margin = d["hsize"], d["centres"], d["radii"], float(d["margin"])
    assert not collider.fits_yade(hsize, radii.max(), margin)
    calls = []
    monkeypatch.setattr(collider, "direct_pairs", lambda *a: calls.append(1) or direct_pairs(*a))
    found = close_pairs(hsize, centres, radii, margin, candidate_pairs(hsize, centres, radii, margin))
    assert calls
    brute = set()
    n = len(radii)
    for sx in range(-6, 7):
        for sy in range(-6, 7):
            for i in range(n):
                for j in range(i, n):
                    if i == j and (sx, sy) <= (0, 0):
                        continue  # a grain and itself, or an image pair counted with the opposite shift
                    d_ij = centres[j] + hsize @ np.array([sx, sy]) - centres[i]
                    if np.hypot(*d_ij) - radii[i] - radii[j] < margin:
                        brute.add((i, j, sx, sy))
    assert found == brute and len(brute) > 5 * n


def test_yade_takes_ordinary_cells():
    """A square cell and one sheared by 30 % with an ordinary margin go to YADE."""
    h = np.eye(2) * 4e-3
    assert collider.fits_yade(h, 3e-4, 1e-4)
    assert collider.fits_yade(np.array([[1.0, 0.3], [0.0, 1.0]]) @ h, 3e-4, 1e-4)
    assert not collider.fits_yade(h, 3e-4, 1.3e-3)  # a bound of 1.9 mm in a 4 mm cell

"""Structure indices on hand-made lattices with known values (no YADE)."""
import doctest
import math

import numpy as np
import pytest

from yade_fe2 import structure
from yade_fe2.cell import Cell, Contacts, Material

R = 0.2e-3
F = 3.0  # N, contact force magnitude
T = Material().thickness


def test_square_lattice(lattice):
    cell = lattice("square", 4, 4, R, fn=-F)
    assert len(cell.contacts) == 32
    assert structure.void_ratio(cell) == pytest.approx(4 / math.pi - 1)
    assert structure.coordination(cell) == pytest.approx(4.0)
    assert structure.coordination(cell, exclude_rattlers=True) == pytest.approx(4.0)
    assert not structure.rattlers(cell).any()
    np.testing.assert_allclose(structure.fabric_tensor(cell), 0.5 * np.eye(2), atol=1e-12)
    assert structure.fabric_ratio(cell) == pytest.approx(1.0)
    # 16 contacts along x and 16 along y, each f⊗l = -F·2r n⊗n, over (8r)²·t
    np.testing.assert_allclose(structure.love_stress(cell), [-F / (2 * R * T), -F / (2 * R * T), 0.0], atol=1e-6)


def test_hex_lattice(lattice):
    cell = lattice("hex", 4, 4, R, fn=-F)
    assert structure.void_ratio(cell) == pytest.approx(2 * math.sqrt(3) / math.pi - 1)
    assert structure.coordination(cell) == pytest.approx(6.0)
    assert structure.fabric_ratio(cell) == pytest.approx(1.0)
    s = structure.love_stress(cell)
    expected = -math.sqrt(3) / 2 * F / (R * T)  # Σ n⊗n = 3/2 I per grain, 2√3 r² per grain
    np.testing.assert_allclose(s, [expected, expected, 0.0], atol=1e-6 * abs(expected))
    idx = structure.indices(cell)
    assert idx["p"] == pytest.approx(-expected)
    assert idx["N"] == 16 and idx["n_contacts"] == 48 and idx["n_rattlers"] == 0


def test_anisotropic_fabric_and_forces(lattice):
    """Only the horizontal contacts of a square lattice carry force: fabric ratio inf, syy = 0."""
    cell = lattice("square", 4, 4, R, fn=-F)
    l = cell.branch_vectors()
    vertical = np.abs(l[:, 1]) > np.abs(l[:, 0])
    cell.contacts.fn[vertical] = 0.0
    np.testing.assert_allclose(structure.fabric_tensor(cell), [[1, 0], [0, 0]], atol=1e-12)
    assert structure.fabric_ratio(cell) == math.inf
    s = structure.love_stress(cell)
    assert s[0] == pytest.approx(-F / (2 * R * T)) and s[1] == pytest.approx(0.0, abs=1e-9)
    # every grain keeps 2 load-bearing contacts: no rattler; coordination counts all contacts
    assert not structure.rattlers(cell).any()
    assert structure.coordination(cell) == 4.0
    assert structure.coordination(cell, exclude_rattlers=True) == pytest.approx(2.0)


def test_tangential_force_stress():
    """One disk touching its right image with a pure tangential force T: sxy = T·2r/(2·4r²·t)."""
    ft = 2.0
    cell = Cell(hsize=np.eye(2) * 2 * R, centres=[[R, R]], radii=[R],
                contacts=Contacts([0], [0], [[1, 0]], [0.0], [ft], [False]))
    np.testing.assert_allclose(structure.love_stress(cell), [0, 0, ft / (4 * R * T)], atol=1e-9)
    # a contact with only a tangential force is not load-bearing
    assert structure.fabric_ratio(cell) == math.inf and structure.load_bearing(cell).sum() == 0


def test_rattlers_removed_iteratively(lattice):
    """A chain lattice-B-A: A has one contact, so it goes; then B has one, so it goes too."""
    base = lattice("square", 4, 4, R, fn=-F)
    c = base.contacts
    centres = np.vstack([base.centres, [[2 * R, 2 * R], [2.2 * R, 2.1 * R]]])  # B = 16, A = 17
    contacts = Contacts(np.r_[c.i, 0, 16], np.r_[c.j, 16, 17], np.vstack([c.shift, [0, 0], [0, 0]]),
                        np.r_[c.fn, -F, -F], np.r_[c.ft, 0, 0], np.r_[c.bonded, False, False])
    cell = Cell(hsize=base.hsize, centres=centres, radii=np.r_[base.radii, 0.1 * R, 0.1 * R], contacts=contacts)
    rat = structure.rattlers(cell)
    assert rat.tolist() == [False] * 16 + [True, True]
    assert structure.coordination(cell) == pytest.approx(2 * 34 / 18)
    assert structure.coordination(cell, exclude_rattlers=True) == pytest.approx(4.0)
    assert structure.indices(cell)["n_rattlers"] == 2


def test_sliding_fraction(lattice):
    cell = lattice("square", 4, 4, R, fn=-F)
    tan = cell.material.tan_phi
    cell.contacts.ft[:8] = F * tan  # at the Coulomb limit
    cell.contacts.ft[8:16] = -0.5 * F * tan
    assert structure.sliding_fraction(cell) == pytest.approx(8 / 32)


def test_empty_contacts():
    cell = Cell(hsize=np.eye(2) * 1e-3, centres=[[0, 0], [5e-4, 5e-4]], radii=[1e-4, 1e-4])
    idx = structure.indices(cell)
    assert idx["coordination"] == 0 and idx["p"] == 0 and idx["fabric_ratio"] == math.inf
    assert idx["n_rattlers"] == 2


def test_module_doctest():
    assert doctest.testmod(structure).failed == 0


def test_sum_of_outer_adds_in_row_order():
    """The same bits on every machine: rows added one after the other, as plain Python floats
    would (a BLAS product's order depends on the processor's kernel)."""
    rng = np.random.default_rng(7)
    a, b = rng.standard_normal((401, 2)), rng.standard_normal((401, 3))
    s = structure.sum_of_outer(a, b)
    for p in range(2):
        for q in range(3):
            acc = 0.0
            for k in range(len(a)):
                acc += float(a[k, p] * b[k, q])
            assert s[p, q] == acc
    assert np.allclose(s, a.T @ b, rtol=1e-12, atol=1e-12)

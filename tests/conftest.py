"""Shared fixtures: hand-made lattices (no YADE) and small packed cells (YADE, once a session)."""
import math
import os

import numpy as np
import pytest

os.environ.setdefault("OMP_NUM_THREADS", "1")

from yade_fe2.cell import Cell, Contacts, Material  # noqa: E402


def csv_without_wall_time(path):
    """The rows of a curve CSV (its header first) as text, without the ``wall_time`` column: equal
    texts mean bitwise equal floats (the files hold ``repr``). Tests import it from here."""
    import csv

    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    k = rows[0].index("wall_time")
    return [r[:k] + r[k + 1:] for r in rows]


class StopTest(Exception):
    """Raised by :func:`stop_after` to stop an element test as Ctrl-C would."""


def stop_after(step):
    """An element test's ``progress`` callback that raises :class:`StopTest` after row ``step``.
    Tests import it from here."""

    def progress(row):
        if row["step"] == step:
            raise StopTest

    return progress


def lattice_cell(kind, nx, ny, r, fn=-1.0, spacing=None, material=None):
    """A periodic ``'square'`` or ``'hex'`` lattice of equal disks of radius ``r``.

    ``spacing`` is the centre distance of neighbours (default 2r: touching). Every neighbour pair
    is one contact with normal force ``fn`` and no tangential force. The hex lattice needs an
    even ``ny``.
    """
    a = 2 * r if spacing is None else spacing
    if kind == "square":
        hsize = np.diag([nx * a, ny * a])
        centres = np.array([[a * (ix + 0.5), a * (iy + 0.5)] for iy in range(ny) for ix in range(nx)])
    elif kind == "hex":
        assert ny % 2 == 0
        h = a * math.sqrt(3) / 2
        hsize = np.diag([nx * a, ny * h])
        centres = np.array([[a * (ix + 0.25 + 0.5 * (iy % 2)), h * (iy + 0.5)] for iy in range(ny) for ix in range(nx)])
    else:
        raise ValueError(kind)
    ci, cj, shifts = [], [], []
    for i in range(len(centres)):
        for j in range(i, len(centres)):
            for s in [(sx, sy) for sx in (-1, 0, 1) for sy in (-1, 0, 1)]:
                if i == j and s <= (0, 0):
                    continue
                l = centres[j] + hsize @ np.array(s) - centres[i]
                if abs(np.linalg.norm(l) - a) < 1e-9 * a:
                    ci.append(i), cj.append(j), shifts.append(s)
    m = len(ci)
    return Cell(hsize=hsize, centres=centres, radii=np.full(len(centres), r),
                material=material or Material(),
                contacts=Contacts(ci, cj, shifts, np.full(m, fn), np.zeros(m), np.zeros(m, bool)))


@pytest.fixture
def lattice():
    """The :func:`lattice_cell` factory."""
    return lattice_cell


@pytest.fixture(scope="session")
def packed30():
    """A 30-grain cell packed with YADE at 0.2 MPa (seed 7); copy it before changing it."""
    from yade_fe2.packing import pack_cell

    return pack_cell(30, seed=7)


@pytest.fixture(scope="session")
def cell50():
    """A dense 50-grain cell packed with YADE at 0.2 MPa (seed 2), for the element tests; not
    modified by them."""
    from yade_fe2.packing import pack_cell

    return pack_cell(50, seed=2)


@pytest.fixture(scope="session")
def loose50():
    """A 50-grain cell packed with contact friction 30° at 0.2 MPa (seed 1): a loose, contractive
    structure (e = 0.29), for the undrained and cyclic tests."""
    from yade_fe2.packing import pack_cell

    return pack_cell(50, seed=1, packing_friction_deg=30.0)


def pytest_configure(config):
    # YADE 2023.02a's own Python sources have invalid escape sequences in docstrings
    config.addinivalue_line("filterwarnings", "ignore:invalid escape sequence:DeprecationWarning")
    config.addinivalue_line("filterwarnings", "ignore:the imp module is deprecated:DeprecationWarning")

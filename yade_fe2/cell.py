"""The periodic unit cell: grains, contacts, material, and its file format.

Conventions (SI units throughout)
---------------------------------
- 2D disks of out-of-plane thickness ``material.thickness`` [m]; the cell volume is
  ``area * thickness`` [m³], so stresses are in Pa.
- The periodic cell is spanned by the columns of ``hsize`` (2×2, [m]); a point ``y`` and its
  image ``y + hsize @ s`` (``s`` integer 2-vector) are the same material point.
- Contact ``c`` joins grain ``i`` to the image of grain ``j`` shifted by ``shift[c]``: branch
  vector ``l = x_j + hsize @ s - x_i``, normal ``n = l/|l|`` (from i to j), tangent
  ``t = (-n_y, n_x)``.
- ``fn``, ``ft`` are the force exerted **on grain i by grain j**, in the (n, t) frame
  (the paper's ``T = (T_n, T_t)``): compression is ``fn < 0``. Grain j receives ``-fn, -ft``.
- Stress tensors: tension positive, compression negative, Voigt order ``(xx, yy, xy)``;
  strains likewise, with *engineering* shear ``gamma_xy = 2 eps_xy`` in Voigt vectors.

File format
-----------
A cell file is a NumPy ``.npz`` archive (``numpy.savez_compressed``) holding the arrays
``hsize (2,2)``, ``centres (N,2)``, ``radii (N,)``, ``rotations (N,)``, ``contact_i (M,)``,
``contact_j (M,)``, ``contact_shift (M,2)``, ``contact_fn (M,)``, ``contact_ft (M,)``,
``contact_bonded (M,)``, ``strain (3,)`` and ``meta``: a JSON string with ``format``
(``"yade-fe2-cell"``), ``version`` (an integer), ``material`` (the :class:`Material` fields) and
``provenance`` (free-form: generator, parameters, software versions). A file of a newer
version than this code reads is refused with a message saying so.
"""
from __future__ import annotations

import copy
import json
import math
import os
from dataclasses import asdict, dataclass, field, fields

import numpy as np

from .errors import CellFormatError, InputError

FORMAT = "yade-fe2-cell"
FORMAT_VERSION = 1


@dataclass
class Material:
    """Contact law of the cell: linear springs, Coulomb friction, cohesion with tension cut-off.

    Parameters
    ----------
    kn, kt : float
        Normal and tangential contact stiffness [N/m], the same for every contact.
    friction_deg : float
        Interparticle friction angle φ [degrees], in [0, 90).
    cohesion : float
        Contact cohesion c [N] of initially bonded contacts (0: cohesionless).
    thickness : float
        Out-of-plane thickness t of the disks [m]; the paper's N–mm units mean t = 1 mm.
    """

    kn: float = 5.0e4
    kt: float = 3.5e4
    friction_deg: float = 25.0
    cohesion: float = 0.0
    thickness: float = 1.0e-3

    def __post_init__(self):
        self.validate()

    def validate(self):
        """Raise :class:`InputError` if a parameter is outside its physical range."""
        for name in ("kn", "kt", "thickness"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise InputError(f"{name} must be a positive number, got {value!r}")
        if not (0.0 <= self.friction_deg < 90.0):
            raise InputError(
                f"friction angle must be in [0°, 90°), got {self.friction_deg!r}°"
            )
        if not (np.isfinite(self.cohesion) and self.cohesion >= 0):
            raise InputError(f"cohesion must be >= 0 N, got {self.cohesion!r}")

    @property
    def tan_phi(self):
        """Friction coefficient tan φ."""
        return math.tan(math.radians(self.friction_deg))


@dataclass
class Contacts:
    """Contact list of a cell (see the module docstring for the conventions)."""

    i: np.ndarray
    j: np.ndarray
    shift: np.ndarray
    fn: np.ndarray
    ft: np.ndarray
    bonded: np.ndarray

    @classmethod
    def empty(cls):
        """A list with no contacts."""
        return cls(
            np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 2), np.int64),
            np.zeros(0), np.zeros(0), np.zeros(0, bool),
        )

    def __post_init__(self):
        self.i = np.asarray(self.i, np.int64).reshape(-1)
        self.j = np.asarray(self.j, np.int64).reshape(-1)
        self.shift = np.asarray(self.shift, np.int64).reshape(-1, 2)
        self.fn = np.asarray(self.fn, float).reshape(-1)
        self.ft = np.asarray(self.ft, float).reshape(-1)
        self.bonded = np.asarray(self.bonded, bool).reshape(-1)
        m = len(self.i)
        for name in ("j", "shift", "fn", "ft", "bonded"):
            if len(getattr(self, name)) != m:
                raise CellFormatError(f"contact array {name!r} has {len(getattr(self, name))} rows, expected {m}")

    def __len__(self):
        return len(self.i)


@dataclass
class Cell:
    """A periodic cell of rigid disks with its contacts and contact law.

    Attributes
    ----------
    hsize : (2, 2) array
        Cell vectors as columns [m].
    centres : (N, 2) array
        Grain centres [m] (need not lie inside the cell).
    radii : (N,) array
        Grain radii [m].
    rotations : (N,) array
        Grain rotations since packing [rad], counter-clockwise.
    material : Material
        Contact law.
    contacts : Contacts
        Current contacts and their forces.
    strain : (3,) array
        Macro strain ``(exx, eyy, gamma_xy)`` accumulated since the cell was made.
    provenance : dict
        How the cell was made (free-form, JSON-serialisable).
    """

    hsize: np.ndarray
    centres: np.ndarray
    radii: np.ndarray
    rotations: np.ndarray = None
    material: Material = field(default_factory=Material)
    contacts: Contacts = field(default_factory=Contacts.empty)
    strain: np.ndarray = None
    provenance: dict = field(default_factory=dict)

    def __post_init__(self):
        self.hsize = np.array(self.hsize, float).reshape(2, 2)
        self.centres = np.array(self.centres, float).reshape(-1, 2)
        self.radii = np.array(self.radii, float).reshape(-1)
        n = len(self.radii)
        self.rotations = np.zeros(n) if self.rotations is None else np.array(self.rotations, float).reshape(-1)
        self.strain = np.zeros(3) if self.strain is None else np.array(self.strain, float).reshape(3)
        if len(self.centres) != n or len(self.rotations) != n:
            raise CellFormatError(
                f"centres ({len(self.centres)}), radii ({n}) and rotations ({len(self.rotations)}) "
                "must have one row per grain"
            )
        if n and (np.any(self.radii <= 0) or not np.all(np.isfinite(self.radii))):
            raise CellFormatError("every grain radius must be a positive finite number")
        if abs(np.linalg.det(self.hsize)) <= 0:
            raise CellFormatError("the cell vectors (hsize columns) are degenerate: zero area")
        c = self.contacts
        if len(c) and (c.i.min() < 0 or c.j.min() < 0 or max(c.i.max(), c.j.max()) >= n):
            raise CellFormatError("a contact refers to a grain index outside 0..N-1")

    @property
    def n_grains(self):
        """Number of grains N."""
        return len(self.radii)

    @property
    def area(self):
        """Cell area [m²]."""
        return abs(float(np.linalg.det(self.hsize)))

    @property
    def volume(self):
        """Cell volume ``area * thickness`` [m³]."""
        return self.area * self.material.thickness

    def branch_vectors(self):
        """Branch vectors ``l = x_j + hsize @ s - x_i`` of the contacts, shape (M, 2)."""
        c = self.contacts
        return self.centres[c.j] + c.shift @ self.hsize.T - self.centres[c.i]

    def copy(self):
        """A deep copy (cells are mutable, FE² restarts iterations from copies)."""
        return copy.deepcopy(self)

    def save(self, path):
        """Write the cell to ``path`` (``.npz`` is appended by NumPy if missing)."""
        meta = {
            "format": FORMAT,
            "version": FORMAT_VERSION,
            "material": asdict(self.material),
            "provenance": self.provenance,
        }
        c = self.contacts
        tmp = f"{path}.tmp.npz"
        np.savez_compressed(
            tmp, meta=np.array(json.dumps(meta)), hsize=self.hsize, centres=self.centres,
            radii=self.radii, rotations=self.rotations, strain=self.strain,
            contact_i=c.i, contact_j=c.j, contact_shift=c.shift, contact_fn=c.fn,
            contact_ft=c.ft, contact_bonded=c.bonded,
        )
        os.replace(tmp, path if str(path).endswith(".npz") else f"{path}.npz")

    @classmethod
    def load(cls, path):
        """Read a cell file written by :meth:`save`.

        Raises
        ------
        CellFormatError
            If the file is missing, not a cell file, of a newer format version, or incomplete.
        """
        if not os.path.isfile(path):
            raise CellFormatError(f"cell file {path!r} does not exist")
        try:
            data = np.load(path, allow_pickle=False)
            meta = json.loads(str(data["meta"]))
        except Exception as exc:
            raise CellFormatError(f"{path!r} is not a yade-fe2 cell file (.npz with 'meta'): {exc}") from exc
        if meta.get("format") != FORMAT:
            raise CellFormatError(f"{path!r} has format {meta.get('format')!r}, expected {FORMAT!r}")
        version = meta.get("version")
        if not isinstance(version, int) or version > FORMAT_VERSION:
            raise CellFormatError(
                f"{path!r} is cell format version {version!r}; this yade-fe2 reads versions up to "
                f"{FORMAT_VERSION}. Upgrade yade-fe2 to read it."
            )
        try:
            known = {f.name for f in fields(Material)}
            material = Material(**{k: v for k, v in meta["material"].items() if k in known})
            contacts = Contacts(
                data["contact_i"], data["contact_j"], data["contact_shift"], data["contact_fn"],
                data["contact_ft"], data["contact_bonded"],
            )
            return cls(
                hsize=data["hsize"], centres=data["centres"], radii=data["radii"],
                rotations=data["rotations"], material=material, contacts=contacts,
                strain=data["strain"], provenance=meta.get("provenance", {}),
            )
        except KeyError as exc:
            raise CellFormatError(f"{path!r} lacks the field {exc.args[0]!r}; it is incomplete") from exc

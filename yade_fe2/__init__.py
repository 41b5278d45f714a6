"""yade-fe2: FE² multiscale analysis of granular soils (Kaneko, Terada, Kyoya & Kishino).

A scikit-fem plane-strain macro model whose material law at every Gauss point is a periodic
cell of disks brought to static equilibrium by a quasi-static granular element method (GEM),
with contact detection by YADE. Units are SI; compression is negative.
"""
from importlib.metadata import PackageNotFoundError, version as _version

from .cell import Cell, Contacts, Material
from .errors import CellFormatError, ConvergenceError, Fe2Error, InputError, YadeNotFoundError

try:
    __version__ = _version("yade-fe2")
except PackageNotFoundError:  # running from a source tree that was not installed
    __version__ = "0+unknown"

__all__ = [
    "Cell", "Contacts", "Material",
    "Fe2Error", "InputError", "CellFormatError", "ConvergenceError", "YadeNotFoundError",
    "__version__",
]

"""FE² macro layer: a scikit-fem plane-strain model whose Gauss points are point laws (GEM cells).

- :mod:`.laws` — the point-law protocol, :class:`LinearElastic`, :class:`HyperbolicElastic`.
- :mod:`.points` — all Gauss-point laws of a model: serial, worker processes, MPI ranks.
- :mod:`.model` — :class:`Model` (mesh, element, BCs, assembly from per-point arrays).
- :mod:`.solver` — :class:`Solver` (displacement-controlled load steps, Newton–Raphson, cutback,
  the rules for stalled iterates past the peak, checkpoints).
- :mod:`.driver` — :func:`run_problem`: points + resume + solve for any boundary value problem.
- :mod:`.runner` — what the ready cases share: output folder, observers, solve, summary counts.
- :mod:`.biaxial` — the paper's biaxial test, :func:`run_biaxial`.
- :mod:`.footing` — a rigid strip footing under a surcharge, :func:`run_footing`.
- :mod:`.output`, :mod:`.checkpoint` — VTK/HDF5/PNG/cell outputs and atomic restart files.
- :mod:`.pointtest` — single-point element tests of a law.
"""
from .biaxial import (BiaxialCase, ElasticFactory, GemFactory, HyperbolicFactory, biaxial_model,
                      law_factory, parse_mesh, run_biaxial)
from .checkpoint import load_checkpoint, save_checkpoint
from .driver import run_problem
from .footing import FootingCase, footing_model, prandtl_nq, run_footing
from .laws import HyperbolicElastic, LinearElastic, isotropic_stress, plane_strain_stiffness
from .model import ELEMENTS, Model
from .points import MPIPoints, PointSet, ProcessPoints, SerialPoints, WorkerError, make_points
from .pointtest import drained_biaxial
from .solver import Solver, StepRecord

__all__ = [
    "Model", "Solver", "StepRecord", "ELEMENTS", "run_problem",
    "LinearElastic", "HyperbolicElastic", "isotropic_stress", "plane_strain_stiffness",
    "PointSet", "SerialPoints", "ProcessPoints", "MPIPoints", "make_points", "WorkerError",
    "BiaxialCase", "biaxial_model", "parse_mesh", "run_biaxial", "law_factory",
    "ElasticFactory", "HyperbolicFactory", "GemFactory",
    "FootingCase", "footing_model", "run_footing", "prandtl_nq",
    "save_checkpoint", "load_checkpoint", "drained_biaxial",
]

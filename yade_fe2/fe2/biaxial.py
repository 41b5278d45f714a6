"""The paper's FE² biaxial test (§5): a plane-strain specimen compressed between platens under a
confining pressure, built on the general :class:`~yade_fe2.fe2.model.Model` API.

Specimen ``width × height`` (default 5 cm × 10 cm); bottom fixed vertically; top displaced down
to the axial strain ``axial_strain``; rough platens (top and bottom laterally fixed) or smooth
(only the bottom node nearest the centre fixed laterally); the confining pressure ``σ3`` acts on
the sides as a dead pressure (traction ``-σ3 n``, reference normals). The laws start at
``σ0 = -σ3 I``, so the initial state is in equilibrium with the side load and an equal top
reaction.

Curve (``curve.csv``, the columns of :mod:`yade_fe2.curves`): ``eyy = ΔH/H0`` (negative in
compression), ``syy = P/L`` with P the sum of the top reactions (per thickness), ``sxx = -σ3``,
``q`` the deviator, ``ev = 1 - V/V0`` with V the area of the deformed mesh, ``exx`` the mean
lateral strain ``V/(V0 (1 + eyy)) - 1``, point-averaged ``coordination``, ``sliding_fraction``
and ``void_ratio`` (NaN if the laws do not report them), Newton ``iterations``, the final
``residual`` and ``wall_time``.

Localization (``localization.csv``, :class:`~yade_fe2.fe2.output.LocalizationLog`): per step
the volume fraction of Gauss points whose cell tangent admits a shear band (loss of
ellipticity, :mod:`yade_fe2.localization`) and the band angles; the summary of
:func:`run_biaxial` gives the first step and axial strain where any point lost it.
"""
from __future__ import annotations

import copy
import math
import os
import re
from dataclasses import asdict, dataclass, field

import numpy as np
import skfem

from ..curves import NAMES, derived
from ..errors import InputError
from .laws import HyperbolicElastic, LinearElastic, isotropic_stress
from .model import ELEMENTS, Model
from .runner import CurveObserver, case_summary, cell_points, run_case, split_case

__all__ = ["BiaxialCase", "biaxial_model", "parse_mesh", "BiaxialCurve", "ElasticFactory",
           "HyperbolicFactory", "GemFactory", "law_factory", "resolve_factory", "run_biaxial", "LAWS"]

LAWS = ("gem", "elastic", "toy")


def parse_mesh(spec):
    """``"NXxNY"`` (or a pair) -> ``(nx, ny)`` elements across the width and the height."""
    if isinstance(spec, str):
        m = re.fullmatch(r"\s*(\d+)\s*[xX×]\s*(\d+)\s*", spec)
        if not m:
            raise InputError(f"mesh must be given as NXxNY (elements across x height), e.g. 4x8; got {spec!r}")
        nx, ny = int(m.group(1)), int(m.group(2))
    else:
        try:
            nx, ny = (int(v) for v in spec)
        except (TypeError, ValueError):
            raise InputError(f"mesh must be a pair (nx, ny) or 'NXxNY', got {spec!r}") from None
    if nx < 1 or ny < 1:
        raise InputError(f"mesh needs at least one element each way, got {nx}x{ny}")
    return nx, ny


@dataclass
class BiaxialCase:
    """Geometry, loading and discretisation of the biaxial test (SI units)."""

    sigma3: float = 2.0e5
    axial_strain: float = 0.05
    steps: int = 50
    mesh: tuple = (4, 8)
    element: str = "q4"
    width: float = 0.05
    height: float = 0.10
    smooth: bool = False

    def __post_init__(self):
        self.mesh = parse_mesh(self.mesh)
        if not (isinstance(self.sigma3, (int, float)) and math.isfinite(self.sigma3) and self.sigma3 > 0):
            raise InputError(f"sigma3 (confining pressure) must be a positive number of Pa, got {self.sigma3!r}")
        if not (isinstance(self.axial_strain, (int, float)) and 0 < self.axial_strain < 0.5):
            raise InputError(f"axial_strain must be in (0, 0.5) (compression magnitude), got {self.axial_strain!r}")
        if not (isinstance(self.steps, (int, np.integer)) and not isinstance(self.steps, bool) and self.steps >= 1):
            raise InputError(f"steps must be an integer >= 1, got {self.steps!r}")
        if self.element not in ELEMENTS:
            raise InputError(f"unknown element {self.element!r}; use one of {', '.join(ELEMENTS)}")
        for name in ("width", "height"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise InputError(f"{name} must be a positive length in m, got {v!r}")
        self.sigma3 = float(self.sigma3)
        self.axial_strain = float(self.axial_strain)
        self.steps = int(self.steps)


def biaxial_model(case):
    """The :class:`Model` of a :class:`BiaxialCase`, and the top vertical DOFs."""
    W, H = case.width, case.height
    nx, ny = case.mesh
    mesh = skfem.MeshQuad.init_tensor(np.linspace(0.0, W, nx + 1), np.linspace(0.0, H, ny + 1))
    model = Model(mesh, case.element)
    tol = 1e-9 * max(W, H)
    bottom = lambda x: np.abs(x[1]) < tol          # noqa: E731
    top = lambda x: np.abs(x[1] - H) < tol         # noqa: E731
    sides = lambda x: (np.abs(x[0]) < tol) | (np.abs(x[0] - W) < tol)  # noqa: E731
    model.fix(bottom, "y")
    model.fix(top, "y", value=-case.axial_strain * H)
    if case.smooth:
        model.fix(("dofs", model.dofs_near((0.5 * W, 0.0), "x")))
    else:
        model.fix(bottom, "x")
        model.fix(top, "x")
    model.add_traction(sides, pressure=case.sigma3)
    return model, model.dofs(top, "y")


class BiaxialCurve(CurveObserver):
    """Observer writing the specimen curve ``curve.csv`` (see the module docstring)."""

    def __init__(self, path, model, case, top_dofs):
        super().__init__(path, model, case, NAMES)
        self.top = np.asarray(top_dofs)
        self.area0 = model.area()

    def quantities(self, rec):
        m, c = self.model, self.case
        eyy = float(np.mean(rec.u[self.top])) / c.height
        P = float(np.sum(rec.reactions[self.top])) / m.thickness
        ratio = m.area(rec.u) / self.area0
        exx = ratio / (1.0 + eyy) - 1.0
        strain = np.array([exx, eyy, 0.0])
        stress = np.array([-c.sigma3, P / c.width, 0.0])
        row = {"exx": exx, "eyy": eyy, "gxy": 0.0, "sxx": stress[0], "syy": stress[1], "sxy": 0.0}
        row.update(derived(strain, stress, ratio))
        return row

    def plot(self, plt):
        """``curve.png``'s figure: the deviator and the volumetric strain against the axial strain."""
        ey = -100 * np.array([r["eyy"] for r in self.rows])
        fig, (a1, a2) = plt.subplots(2, 1, figsize=(5, 6), sharex=True)
        a1.plot(ey, 1e-6 * np.array([r["q"] for r in self.rows]), "o-", ms=2)
        a1.set_ylabel("deviator q = σ1 − σ3 [MPa]")
        a2.plot(ey, 100 * np.array([r["ev"] for r in self.rows]), "o-", ms=2)
        a2.set_ylabel("ε_v = 1 − V/V0 [%] (contraction +)")
        a2.set_xlabel("axial strain −ε_y [%]")
        for a in (a1, a2):
            a.grid(True, alpha=0.3)
        return fig


# ------------------------------------------------------------------------------ law factories
@dataclass
class ElasticFactory:
    """Plane-strain linear elastic points pre-stressed to ``-σ3 I``."""

    sigma3: float
    young: float = 5.0e7
    poisson: float = 0.3

    def __call__(self, point):
        return LinearElastic(self.young, self.poisson, stress0=isotropic_stress(self.sigma3))


@dataclass
class HyperbolicFactory:
    """:class:`~yade_fe2.fe2.laws.HyperbolicElastic` points pre-stressed to ``-σ3 I``.

    The shear strength is ``tau_max = σ3 sinφ / (1 - sinφ)`` (the Mohr–Coulomb radius at σ3 for
    the friction angle ``phi_deg``). ``heterogeneity`` > 0 scales the shear modulus and
    strength of every point by an independent factor ``exp(heterogeneity · N(0, 1))`` drawn
    from ``(seed, point)``. ``delay`` and ``max_dstrain`` are passed to the law (testing)."""

    sigma3: float
    bulk: float = 4.8e7
    shear: float = 1.9e7
    phi_deg: float = 30.0
    heterogeneity: float = 0.0
    seed: int = 0
    delay: float = 0.0
    delay_points: int = 1
    max_dstrain: float = math.inf

    def __call__(self, point):
        s = math.sin(math.radians(self.phi_deg))
        tau = self.sigma3 * s / (1.0 - s)
        f = 1.0
        if self.heterogeneity:
            f = math.exp(self.heterogeneity * np.random.default_rng([self.seed, point]).standard_normal())
        return HyperbolicElastic(self.bulk, self.shear * f, tau * f, stress0=isotropic_stress(self.sigma3),
                                 max_dstrain=self.max_dstrain,
                                 delay=self.delay if point < self.delay_points else 0.0)


@dataclass
class GemFactory:
    """GEM cells: ``yade_fe2.packing.pack_cell(grains, seed=..., p0=p0)`` then
    ``yade_fe2.gem_law.GemLaw.consolidated(cell, σ3, **options)``.

    ``p0`` (the packing pressure, Pa) defaults to σ3: a cell packed at a higher pressure and
    unloaded to σ3 is overconsolidated, and measured stiffer to solve (a 400-grain cell unloaded
    from 0.2 to 0.1 MPa needed 270 iterations for a 1e-3 strain step, one packed at 0.1 MPa 28).

    Homogeneous (default): one cell, seed ``seed``, for every point; :meth:`prepare` packs it
    once in the main process (it then travels with the factory), and each process consolidates
    it once and deep-copies the law to its points. Heterogeneous: point ``i`` packs its own
    random cell, seeded from ``(seed, i)``, where it lives.
    """

    sigma3: float
    grains: int = 200
    seed: int = 0
    heterogeneous: bool = False
    p0: float | None = None
    friction_deg: float = 25.0
    options: dict = field(default_factory=dict)
    cell: object = field(default=None, repr=False, compare=False)

    def cell_seed(self, point):
        if not self.heterogeneous:
            return int(self.seed)
        return int(np.random.SeedSequence([int(self.seed), int(point)]).generate_state(1)[0])

    def _import(self):
        try:
            from ..gem_law import GemLaw
            from ..packing import pack_cell
        except ModuleNotFoundError as exc:
            if exc.name not in ("yade_fe2.gem_law", "yade_fe2.packing"):
                raise
            raise InputError(f"the GEM point law needs {exc.name}, which this installation lacks; "
                             "use --law toy or --law elastic meanwhile") from exc
        return GemLaw, pack_cell

    def pack(self, point):
        """The packed (unconsolidated) cell of ``point``."""
        _, pack_cell = self._import()
        from ..cell import Material

        return pack_cell(self.grains, seed=self.cell_seed(point), material=Material(friction_deg=self.friction_deg),
                         p0=self.sigma3 if self.p0 is None else self.p0)

    def prepare(self):
        """Pack the shared cell of a homogeneous run (call once, before the points are built)."""
        if not self.heterogeneous and self.cell is None:
            self.cell = self.pack(0)

    def make(self, point):
        """Pack (or take the shared cell) and consolidate: the one place that calls the micro API."""
        GemLaw, _ = self._import()
        shared = self.cell is not None and not self.heterogeneous
        cell = self.cell.copy() if shared else self.pack(point)
        return GemLaw.consolidated(cell, self.sigma3, **self.options)

    def __call__(self, point):
        if self.heterogeneous:
            return self.make(point)
        proto = self.__dict__.get("_proto")
        if proto is None:
            proto = self.__dict__["_proto"] = self.make(point)
        return copy.deepcopy(proto)

    def __getstate__(self):
        return {k: v for k, v in self.__dict__.items() if k != "_proto"}


def resolve_factory(factory, law, pressure, cell_options=None, **law_kw):
    """``factory`` if given (then without ``cell_options``), else :func:`law_factory` of ``law`` for
    points starting at the isotropic ``pressure``."""
    if factory is None:
        return law_factory(law, pressure, cell_options=cell_options, **law_kw)
    if cell_options:
        raise InputError("cell_options are for the named GEM law; give them to your factory instead")
    return factory


def law_factory(law, sigma3, grains=200, seed=0, heterogeneous=False, friction_deg=25.0, cell_options=None):
    """The factory of a named law: ``"gem"``, ``"elastic"`` or ``"toy"`` (HyperbolicElastic);
    ``friction_deg`` is the contact friction angle of GEM cells, ``cell_options`` a dict of
    :class:`~yade_fe2.gem.SolverOptions` fields for them (default: none, the defaults)."""
    if cell_options and law != "gem":
        raise InputError(f"cell options are settings of GEM cells; law {law!r} has none")
    if law == "gem":
        if not (isinstance(grains, int) and grains >= 2):
            raise InputError(f"grains must be an integer >= 2, got {grains!r}")
        if not 0.0 <= friction_deg < 90.0:
            raise InputError(f"friction angle must be in [0°, 90°), got {friction_deg!r}°")
        options = {}
        if cell_options:
            from ..gem import SolverOptions

            try:
                SolverOptions(**cell_options)
            except TypeError as exc:
                raise InputError(f"cell options: {exc}") from None
            options = {"options": dict(cell_options)}
        return GemFactory(sigma3, grains=grains, seed=seed, heterogeneous=heterogeneous, friction_deg=friction_deg,
                          options=options)
    if law == "elastic":
        if heterogeneous:
            raise InputError("--heterogeneous needs --law gem or toy (the elastic law has no randomness)")
        return ElasticFactory(sigma3)
    if law == "toy":
        return HyperbolicFactory(sigma3, heterogeneity=0.1 if heterogeneous else 0.0, seed=seed)
    raise InputError(f"unknown law {law!r}; use one of {', '.join(LAWS)}")


# ------------------------------------------------------------------------------ the run
def run_biaxial(out, case=None, *, law="elastic", factory=None, grains=200, seed=0, heterogeneous=False,
                friction_deg=25.0, save_cells="centre", cell_options=None, **kw):
    """Run the FE² biaxial test and write its outputs to the folder ``out``.

    Parameters
    ----------
    out : str
        Output folder: ``curve.csv``, ``localization.csv``, ``mesh.pvd``/``points.pvd`` +
        ``vtk/``, ``results.h5``, ``curve.png``/``mesh.png``/``gamma_max.png``/``ellipticity.png``,
        ``cells/`` and ``checkpoint.pkl``.
    case : BiaxialCase, optional
        Or its fields as keywords (``sigma3``, ``axial_strain``, ``steps``, ``mesh``,
        ``element``, ``smooth``, ``width``, ``height``).
    law : {"gem", "elastic", "toy"}
        Named law (see :func:`law_factory`), unless ``factory`` is given.
    factory : callable, optional
        Any picklable ``factory(point_index) -> PointLaw`` (its ``repr`` enters the run config).
    mode, workers
        ``"serial"``, ``"processes"`` (``workers`` processes) or ``"mpi"``.
    resume : bool
        Continue from ``out/checkpoint.pkl`` (fresh start if there is none).
    overwrite : bool
        Allow a fresh run over a folder that holds a checkpoint.
    save_cells : "centre", "none" or list of int
        Gauss points whose committed cell is saved after every step.
    vtk, hdf5, plots, plot_every
        Output switches; PNGs every ``plot_every`` steps (default steps/10) and at the end.
    tol, max_iter, max_cutbacks, accept_tol, follow_tol, last_follow_tol
        Newton tolerance, iterations and cutbacks (:class:`~yade_fe2.fe2.solver.Solver`);
        where Newton stalls at a residual of at most ``follow_tol`` (None: never; at the
        smallest sub-step ``last_follow_tol``), the cells follow the iterates to convergence
        (steps counted as ``followed_steps``, those at the smallest sub-step also as
        ``last_followed_steps``);
        ``accept_tol`` (off by default) accepts a stalled iterate whose residual is at most it;
        such steps keep that residual in ``curve.csv`` and are counted as ``loose_steps``.
    line_search : int
        Largest number of halvings of a Newton correction that makes a cell fail or multiplies
        the unbalanced force more than tenfold (default 0: none); halvings counted as ``backtracks``.
    collapse_jump : float or None
        At the smallest sub-step, the cells also follow a stalled iterate above
        ``last_follow_tol`` where a cell has collapsed: its stress jumped by more than this
        fraction of its pressure beyond its tangent's prediction (default 0.1; None: never);
        counted as ``collapse_steps``, the points listed as ``collapsed_points``.
    last_follow_iter : int or None
        Iterations allowed while the cells follow at the smallest sub-step (default None:
        3 × ``max_iter``).
    max_strain_change : float or None
        Largest change of a Gauss point's strain by one Newton correction at the smallest
        sub-step; larger ones are scaled down to it (default 1e-2; None: no limit), counted as ``capped_corrections``.
    grow_after : int or None
        Converged sub-steps in a row after which a cut-back sub-step doubles again (default None:
        never; the validation studies ran without it), counted as ``regrown_substeps``.
    cell_options : dict, optional
        :class:`~yade_fe2.gem.SolverOptions` fields of the GEM cells of ``law="gem"`` (e.g.
        ``{"restart_first": False, "path_first": True}``); not with ``factory``.

    Returns
    -------
    dict
        Summary (``peak_deviator``, ``axial_strain_at_peak``, ``wall_time``,
        ``newton_iterations``, ...), or None on MPI ranks other than 0.
    """
    case, kw = split_case(BiaxialCase, case, kw)
    factory = resolve_factory(factory, law, case.sigma3, cell_options, grains=grains, seed=seed,
                              heterogeneous=heterogeneous, friction_deg=friction_deg)
    model, top = biaxial_model(case)
    cells = cell_points(model, {"centre": (0.5 * case.width, 0.5 * case.height)}, save_cells)
    curve = BiaxialCurve(os.path.join(out, "curve.csv"), model, case, top)
    done = run_case(out, model, factory, case.steps, curve, {"case": asdict(case), "law": repr(factory)},
                    cells=cells, **kw)
    if done is None:
        return None
    rows = curve.rows
    k = int(np.argmax([r["q"] for r in rows]))
    return {
        **case_summary(out, done, model, curve, cells, ("axial_strain", lambda r: -r["eyy"])),
        "peak_deviator": float(rows[k]["q"]),
        "axial_strain_at_peak": float(-rows[k]["eyy"]),
        "peak_stress_ratio": float(rows[k]["stress_ratio"]),
        "final_ev": float(rows[-1]["ev"]),
    }

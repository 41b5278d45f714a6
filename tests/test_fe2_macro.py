"""FE² macro layer: agreement with plain scikit-fem, patch test, Newton rate, cutback, bad input."""
import contextlib
import math
import os

import numpy as np
import pytest
import skfem
from skfem.models.elasticity import lame_parameters, linear_elasticity

from yade_fe2 import cli
from yade_fe2.cell import Cell
from yade_fe2.errors import ConvergenceError, InputError
from yade_fe2.fe2 import (BiaxialCase, ElasticFactory, HyperbolicElastic, HyperbolicFactory, Model,
                          biaxial_model, drained_biaxial, isotropic_stress, law_factory, parse_mesh, run_biaxial,
                          run_problem)
from yade_fe2.fe2.laws import LinearElastic
from yade_fe2.fe2.points import SerialPoints
from yade_fe2.localization import ellipticity

E, NU, S3 = 5.0e7, 0.3, 2.0e5


def plain_elastic_biaxial(case):
    """The same rough-platen compression as a plain scikit-fem linear elasticity solve."""
    W, H = case.width, case.height
    mesh = skfem.MeshQuad.init_tensor(np.linspace(0, W, case.mesh[0] + 1), np.linspace(0, H, case.mesh[1] + 1))
    elem = {"q4": skfem.ElementQuad1(), "q8": skfem.ElementQuadS2(), "q9": skfem.ElementQuad2()}[case.element]
    basis = skfem.Basis(mesh, skfem.ElementVector(elem), intorder=2 if case.element == "q4" else 4)
    K = linear_elasticity(*lame_parameters(E, NU)).assemble(basis)
    top = basis.get_dofs(lambda x: np.isclose(x[1], H))
    bottom = basis.get_dofs(lambda x: np.isclose(x[1], 0.0))
    D = np.concatenate([top.all(), bottom.all()])
    x = np.zeros(basis.N)
    x[top.all("u^2")] = -case.axial_strain * H
    return skfem.solve(*skfem.condense(K, np.zeros(basis.N), x=x, D=D)), K, top.all("u^2")


@pytest.mark.parametrize("element", ["q4", "q8", "q9"])
def test_linear_elastic_matches_plain_scikit_fem(element):
    case = BiaxialCase(sigma3=S3, axial_strain=0.01, steps=1, mesh="3x5", element=element)
    model, top = biaxial_model(case)
    solver = run_problem(model, ElasticFactory(S3, E, NU), 1)
    u_ref, K, top_ref = plain_elastic_biaxial(case)
    assert np.array_equal(top, top_ref)
    scale = np.abs(u_ref).max()
    assert np.abs(solver.u - u_ref).max() <= 1e-12 * scale
    # top reaction: initial σ3·L plus the elastic increment
    P = (solver.fint - model.external_force(1.0))[top].sum()
    P_ref = -S3 * case.width + (K @ u_ref)[top_ref].sum()
    assert P == pytest.approx(P_ref, rel=1e-11)
    assert solver.records[-1]["iterations"] == 1  # the linear predictor is exact


def test_proportional_traction_matches_plain_scikit_fem():
    mesh = skfem.MeshQuad.init_tensor(np.linspace(0, 1, 4), np.linspace(0, 2, 6))
    model = Model(mesh, "q8")
    model.fix(lambda x: np.isclose(x[1], 0.0))
    model.add_traction(lambda x: np.isclose(x[1], 2.0), traction=(1e4, -2e4), proportional=True)
    solver = run_problem(model, lambda p: HyperbolicElastic(1e8, 5e7, 1e20), 2)  # tau_max → ∞: linear
    basis = skfem.Basis(mesh, skfem.ElementVector(skfem.ElementQuadS2()), intorder=4)
    lam, mu = 1e8 - 5e7, 5e7
    K = linear_elasticity(lam, mu).assemble(basis)
    D = basis.get_dofs(lambda x: np.isclose(x[1], 0.0)).all()
    u = skfem.solve(*skfem.condense(K, model.external_force(1.0), D=D))
    assert np.abs(solver.u - u).max() <= 1e-9 * np.abs(u).max()


def test_homogeneous_patch_equals_single_point_drained_biaxial(tmp_path):
    steps, strain = 8, 0.02
    factory = HyperbolicFactory(S3)
    summary = run_biaxial(str(tmp_path), law="toy", factory=factory, sigma3=S3, axial_strain=strain,
                          steps=steps, mesh="2x4", element="q8", smooth=True, tol=1e-11,
                          vtk=False, plots=False, save_cells="none")
    point = drained_biaxial(factory(0), strain, steps)
    import h5py

    from yade_fe2.curves import read_curve

    curve = read_curve(os.path.join(tmp_path, "curve.csv"))
    with h5py.File(os.path.join(tmp_path, "results.h5")) as f:
        stress = f["steps"][f"{steps:06d}"]["stress"][()]
    ref = np.array([point["sxx"][-1], point["syy"][-1], point["sxy"][-1]])
    assert np.abs(stress - ref).max() <= 1e-8 * S3            # the same stress at every point
    assert np.allclose(curve["syy"], point["syy"], rtol=1e-9, atol=0)
    assert np.allclose(curve["ev"], point["ev"], rtol=1e-7, atol=1e-12)
    assert np.allclose(curve["exx"], point["exx"], rtol=1e-7, atol=1e-12)
    assert summary["peak_deviator"] == pytest.approx(point["sxx"][-1] - point["syy"][-1], rel=1e-9)


def test_newton_converges_quadratically():
    case = BiaxialCase(sigma3=S3, axial_strain=0.01, steps=1, mesh="2x4", element="q4")
    model, _ = biaxial_model(case)
    res = run_problem(model, HyperbolicFactory(S3), 1, tol=1e-14, max_iter=30).records[-1]["residuals"]
    print("residuals:", " ".join(f"{r:.2e}" for r in res))
    asym = [(a, b) for a, b in zip(res, res[1:]) if b > 1e-13]
    assert len(asym) >= 3
    for a, b in asym:
        assert b <= a * a  # quadratic with constant < 1
    r = [a for a, _ in asym] + [asym[-1][1]]
    order = math.log(r[-1] / r[-2]) / math.log(r[-2] / r[-3])
    assert order > 1.8


def test_step_cutback_recovers_and_fails_clearly(tmp_path):
    case = dict(sigma3=S3, axial_strain=0.01, steps=2, mesh="2x4", vtk=False, hdf5=False, plots=False,
                save_cells="none")
    ref = run_biaxial(str(tmp_path / "ref"), factory=HyperbolicFactory(S3), **dict(case, steps=8))
    # the laws refuse increments above 0.004: a step of 0.005 must be cut to quarters
    out = run_biaxial(str(tmp_path / "cut"), factory=HyperbolicFactory(S3, max_dstrain=0.002),
                      mode="processes", workers=2, **case)
    assert out["cutbacks"] >= 1
    from yade_fe2.curves import read_curve

    a, b = read_curve(str(tmp_path / "cut" / "curve.csv")), read_curve(str(tmp_path / "ref" / "curve.csv"))
    assert np.allclose(a["syy"], b["syy"][::4], rtol=1e-6)
    with pytest.raises(ConvergenceError, match="failed even after 2 cutbacks"):
        run_biaxial(str(tmp_path / "fail"), factory=HyperbolicFactory(S3, max_dstrain=1e-5), max_cutbacks=2, **case)


class HardStart(HyperbolicElastic):
    """A law that refuses trial increments above 3e-4 (max norm) while its committed |ε_yy| is
    below 1e-3: a hard first fifth of a 0.5 % step, which needs 1/32 of the step, and easy
    afterwards. ``crash_at``: raise RuntimeError (a crash, not a cell failure) at that commit,
    counted over all points in the process."""

    crash_at = None
    commits = 0

    def __init__(self, point):
        super().__init__(4.8e7, 1.9e7, 2e5, stress0=isotropic_stress(S3))

    def trial(self, dstrain):
        if abs(self.strain[1]) < 1e-3 and np.max(np.abs(dstrain)) > 3e-4:
            raise ConvergenceError("increment above 3e-4 at the hard start", residual=math.inf)
        return super().trial(dstrain)

    def commit(self):
        HardStart.commits += 1
        if HardStart.commits == HardStart.crash_at:
            raise RuntimeError("crash")
        super().commit()


def test_cut_back_sub_steps_grow_again_and_resume_the_same(tmp_path):
    """Step 1 is cut to 1/32 by the hard start. Without grow_after its 32 sub-steps keep that
    size; with grow_after=2 they double after two converged ones (and are cut again while the
    law still refuses them), back to a half step once the start is passed: fewer sub-steps, the
    same curve (the law is a function of the strain), and a run that crashes mid-step and is
    resumed makes the same sub-steps and curve to the last bit."""
    from yade_fe2.curves import read_curve
    from yade_fe2.fe2.checkpoint import load_checkpoint

    kw = dict(sigma3=S3, axial_strain=0.01, steps=2, mesh="1x2", smooth=True, vtk=False, hdf5=False,
              plots=False, save_cells="none", max_cutbacks=6)
    plain = run_biaxial(str(tmp_path / "plain"), factory=HardStart, **kw)
    grown = run_biaxial(str(tmp_path / "grown"), factory=HardStart, grow_after=2, **kw)
    assert plain["regrown_substeps"] == 0 and grown["regrown_substeps"] >= 5
    a, b = read_curve(str(tmp_path / "plain" / "curve.csv")), read_curve(str(tmp_path / "grown" / "curve.csv"))

    def substeps(run):
        return [r["substeps"] for r in load_checkpoint(str(tmp_path / run / "checkpoint.pkl"))["solver"]["records"]]

    assert substeps("plain")[1:] == [32, 1]
    assert 8 <= substeps("grown")[1] <= 20 and substeps("grown")[2] == 1
    np.testing.assert_allclose(b["syy"], a["syy"], rtol=1e-7)
    np.testing.assert_allclose(b["sxx"], -S3, rtol=1e-5)

    out = str(tmp_path / "crashed")
    HardStart.commits, HardStart.crash_at = 0, 8 * 11   # 8 points: the 11th converged sub-step
    try:
        with pytest.raises(RuntimeError, match="crash"):
            run_biaxial(out, factory=HardStart, grow_after=2, **kw)
    finally:
        HardStart.crash_at = None
    saved = load_checkpoint(os.path.join(out, "checkpoint.pkl"))["solver"]
    assert saved["step"] == 0 and saved["pos"] > 0 and saved["regrown_substeps"] >= 1
    again = run_biaxial(out, factory=HardStart, grow_after=2, resume=True, **kw)
    c = read_curve(os.path.join(out, "curve.csv"))
    assert again["regrown_substeps"] == grown["regrown_substeps"]
    assert substeps("crashed") == substeps("grown")
    assert np.array_equal(c["syy"], b["syy"]) and np.array_equal(c["exx"], b["exx"])
    with pytest.raises(InputError, match="grow_after"):
        run_biaxial(str(tmp_path / "bad"), factory=HardStart, grow_after=0, **kw)


def test_a_stopped_run_resumes_with_more_cutbacks(tmp_path):
    """The hard start needs 1/32 of a step: with 4 cut-backs the run stops in step 1, and
    resumed with 6 it ends with the curve of a run that had 6 from the start, to the last bit.
    A run that crashes in mid-step resumes with 8 (the checkpoint's position rescaled to the
    finer unit) to the same curve, and with 4 it is refused: its sub-step is finer than 4 allow.
    The changes are kept in the summary; other settings still may not change."""
    from yade_fe2.curves import read_curve
    from yade_fe2.fe2.checkpoint import load_checkpoint

    kw = dict(sigma3=S3, axial_strain=0.01, steps=2, mesh="1x2", smooth=True, vtk=False, hdf5=False,
              plots=False, save_cells="none")
    plain = run_biaxial(str(tmp_path / "plain"), factory=HardStart, max_cutbacks=6, **kw)
    ref = read_curve(str(tmp_path / "plain" / "curve.csv"))
    out = str(tmp_path / "stopped")
    with pytest.raises(ConvergenceError, match="failed even after 4 cutbacks.*--resume --max-cutbacks"):
        run_biaxial(out, factory=HardStart, max_cutbacks=4, **kw)
    with pytest.raises(InputError, match="other parameters.*sigma3.*only max_iter, max_cutbacks"):
        run_biaxial(out, factory=HardStart, max_cutbacks=6, resume=True, **dict(kw, sigma3=3e5))
    again = run_biaxial(out, factory=HardStart, max_cutbacks=6, resume=True, **kw)
    assert again["budget_changes"] == [{"step": 0, "lam": 0.0, "changed": {"max_cutbacks": [4, 6]}}]
    assert plain["budget_changes"] == []
    c = read_curve(os.path.join(out, "curve.csv"))
    assert np.array_equal(c["syy"], ref["syy"]) and np.array_equal(c["exx"], ref["exx"])

    out = str(tmp_path / "crashed")
    HardStart.commits, HardStart.crash_at = 0, 8 * 11   # 8 points: the 11th converged sub-step of 1/32
    try:
        with pytest.raises(RuntimeError, match="crash"):
            run_biaxial(out, factory=HardStart, max_cutbacks=6, **kw)
    finally:
        HardStart.crash_at = None
    saved = load_checkpoint(os.path.join(out, "checkpoint.pkl"))["solver"]
    assert saved["step"] == 0 and saved["pos"] == 10 * 2 and saved["level"] == 5
    with pytest.raises(InputError, match="sub-step of 1/32 .*max_cutbacks >= 5"):
        run_biaxial(out, factory=HardStart, max_cutbacks=4, resume=True, **kw)
    finer = run_biaxial(out, factory=HardStart, max_cutbacks=8, resume=True, **kw)
    assert finer["budget_changes"][0]["lam"] == 10 / 32 / 2 and finer["cutbacks"] == plain["cutbacks"]
    c = read_curve(os.path.join(out, "curve.csv"))
    assert np.array_equal(c["syy"], ref["syy"]) and np.array_equal(c["exx"], ref["exx"])


class Jump(HyperbolicElastic):
    """A law whose σ_xx jumps (by σ3) at ε_xx = 0.001: no lateral equilibrium exists near it."""

    def __init__(self, point):
        super().__init__(4.8e7, 1.9e7, 1e20, stress0=isotropic_stress(S3))

    def response(self, strain):
        stress, tangent = super().response(strain)
        return stress + (S3 if strain[0] > 0.001 else 0.0) * np.array([1.0, 0.0, 0.0]), tangent


@pytest.mark.parametrize("last_follow_iter", [None, 25])
def test_newton_stagnation_is_detected(tmp_path, last_follow_iter):
    """No lateral equilibrium exists: Newton stalls at every sub-step; at the smallest one the
    jump reads as a collapse (see the Collapse test below), so the points follow the iterates,
    which does not help either, for last_follow_iter iterations (default 3 × max_iter = 60), and
    the run stops with a clear error."""
    n = 60 if last_follow_iter is None else last_follow_iter
    with pytest.raises(ConvergenceError, match=f"after 1 cutbacks.*Newton did not converge in {n} iterations "
                                               "with the points following the iterates") as info:
        run_biaxial(str(tmp_path), factory=Jump, axial_strain=0.01, steps=2, mesh="1x2", smooth=True,
                    max_cutbacks=1, vtk=False, hdf5=False, plots=False, last_follow_iter=last_follow_iter)
    assert info.value.state["step"] == 1
    with pytest.raises(InputError, match="last_follow_iter"):
        run_biaxial(str(tmp_path / "bad"), factory=Jump, max_iter=20, last_follow_iter=10)


class Lock(Jump):
    """A jump of σ_xx by ``jump`` σ3 (a slip cascade; 2e-4) at ε_xx = ``threshold``, with memory:
    once passed, the jump stays."""

    threshold = math.inf
    jump = 2e-4

    def __init__(self, point):
        super().__init__(point)
        self.locked = False

    def trial(self, dstrain):
        self._locked = self.locked or self.strain[0] + dstrain[0] > self.threshold
        return super().trial(dstrain)

    def response(self, strain):
        stress, tangent = HyperbolicElastic.response(self, strain)
        return stress + (self.jump * S3 if self._locked else 0.0) * np.array([1.0, 0.0, 0.0]), tangent

    def commit(self):
        super().commit()
        self.locked = self._locked

    @classmethod
    @contextlib.contextmanager
    def armed(cls, tmp_path, **kw):
        """The lock's threshold 2e-7 below ε_xx at the end of step 1 of the run ``kw`` without
        it (run in ``tmp_path/smooth``), and back at infinity afterwards."""
        from yade_fe2.curves import read_curve

        run_biaxial(str(tmp_path / "smooth"), factory=cls, **kw)
        cls.threshold = read_curve(str(tmp_path / "smooth" / "curve.csv"))["exx"][1] - 2e-7
        try:
            yield
        finally:
            cls.threshold = math.inf


def test_points_that_follow_the_iterates_keep_a_cascade_and_converge(tmp_path):
    """The jump of Lock just below the lateral strain of step 1's equilibrium without it, and
    above the one with it: Newton alternates between iterates with and without the jump, so the
    step fails, however cut; with the points following the iterates from the stall on, the jump
    stays and Newton converges to 1e-6 in every step, at lateral equilibrium with σ3 (σ_xx = -σ3
    at every point: smooth platens, uniform state), and the same with the points in workers."""
    from yade_fe2.curves import read_curve

    kw = dict(axial_strain=0.01, steps=2, mesh="1x2", smooth=True, max_cutbacks=1, vtk=False, hdf5=False,
              plots=False, save_cells="none")
    with Lock.armed(tmp_path, **kw):
        with pytest.raises(ConvergenceError, match="Newton stagnates|Newton is diverging"):
            run_biaxial(str(tmp_path / "restart"), factory=Lock, follow_tol=None, **kw)
        out = run_biaxial(str(tmp_path / "follow"), factory=Lock, **kw)
        run_biaxial(str(tmp_path / "workers"), factory=Lock, mode="processes", workers=2, **kw)
    assert out["followed_steps"] >= 1 and out["cutbacks"] == 0
    c = read_curve(str(tmp_path / "follow" / "curve.csv"))
    assert np.all(c["residual"][1:] <= 1e-6)
    np.testing.assert_allclose(c["sxx"], -S3, rtol=1e-5)
    w = read_curve(str(tmp_path / "workers" / "curve.csv"))
    for name in ("sxx", "syy", "ev", "iterations"):
        np.testing.assert_array_equal(w[name], c[name])  # the same when the points live in workers


class BigLock(Lock):
    """Lock with a jump of 5e-3 σ3: Newton stalls at a residual of 2.8e-3, above FOLLOW_TOL."""

    jump = 5e-3


def test_points_follow_from_a_higher_floor_at_the_smallest_sub_step(tmp_path):
    """A cascade whose residual floor (2.8e-3) lies above follow_tol (1e-3): the run stops
    without last_follow_tol; with it (the default, 3e-2) the points follow at the smallest
    sub-step only, and every step converges to 1e-6 at lateral equilibrium."""
    from yade_fe2.curves import read_curve

    kw = dict(axial_strain=0.01, steps=2, mesh="1x2", smooth=True, max_cutbacks=1, vtk=False, hdf5=False,
              plots=False, save_cells="none")
    with BigLock.armed(tmp_path, **kw):
        with pytest.raises(ConvergenceError, match="after 1 cutbacks.*Newton stagnates"):
            run_biaxial(str(tmp_path / "stop"), factory=BigLock, last_follow_tol=None, **kw)
        out = run_biaxial(str(tmp_path / "last"), factory=BigLock, **kw)
    assert out["last_followed_steps"] == out["followed_steps"] >= 1 and out["cutbacks"] >= 1
    c = read_curve(str(tmp_path / "last" / "curve.csv"))
    assert np.all(c["residual"][1:] <= 1e-6)
    np.testing.assert_allclose(c["sxx"], -S3, rtol=1e-5)


class Collapse(Lock):
    """Lock with a jump of 0.3 σ3, 0.18 of the pressure: a cell that collapses. Newton stalls at
    a residual of 0.19 however small the step, above last_follow_tol."""

    jump = 0.3


def test_points_follow_a_collapsed_cell_at_the_smallest_sub_step(tmp_path):
    """A collapse (a stress jump beyond collapse_jump of the pressure, larger than the tangent's
    prediction for the sub-step): without the rule the run stops at 1/16 of step 1; with it the
    points follow from the stalled iterate there, every step converges to 1e-6 at lateral
    equilibrium, and the summary names the collapsed points (all 8: the state is uniform)."""
    from yade_fe2.curves import read_curve

    kw = dict(axial_strain=0.01, steps=2, mesh="1x2", smooth=True, max_cutbacks=4, vtk=False, hdf5=False,
              plots=False, save_cells="none")
    with Collapse.armed(tmp_path, **kw):
        with pytest.raises(ConvergenceError, match="after 4 cutbacks.*Newton stagnates"):
            run_biaxial(str(tmp_path / "stop"), factory=Collapse, collapse_jump=None, **kw)
        with pytest.raises(ConvergenceError, match="after 4 cutbacks.*Newton stagnates"):
            run_biaxial(str(tmp_path / "high"), factory=Collapse, collapse_jump=0.25, **kw)  # jump 0.18 < 0.25
        out = run_biaxial(str(tmp_path / "collapse"), factory=Collapse, **kw)
    assert out["collapse_steps"] == 1 and out["collapsed_points"] == list(range(8))
    assert out["last_followed_steps"] == out["followed_steps"] == 1 and out["cutbacks"] == 4
    c = read_curve(str(tmp_path / "collapse" / "curve.csv"))
    assert np.all(c["residual"][1:] <= 1e-6)
    np.testing.assert_allclose(c["sxx"], -S3, rtol=1e-5)
    with pytest.raises(InputError, match="collapse_jump"):
        run_biaxial(str(tmp_path / "bad"), factory=Collapse, collapse_jump=-1.0, **kw)


class Arctan(HyperbolicElastic):
    """σ_xx = -σ3 + S atan(x), x = (ε_xx + ε_yy²/0.05) / 1e-3, other components elastic: on smooth
    platens the lateral equilibrium is Newton's method on atan, which from x = 2 (the linear
    predictor of a 1 % step) overshoots to x = -3.5 and diverges. Beyond |x| = 3 the law fails
    (``beyond = "fail"``, as a cell that cannot reach equilibrium) or stiffens a thousandfold
    (``"stiff"``)."""

    beyond = "fail"
    S, W = 2e5, 1e-3

    def __init__(self, point):
        super().__init__(4.8e7, 1.9e7, 1e20, stress0=isotropic_stress(S3))

    def response(self, strain):
        stress, tangent = super().response(strain)
        x = (strain[0] + strain[1] ** 2 / 0.05) / self.W
        dx = np.array([1.0, 2.0 * strain[1] / 0.05, 0.0]) / self.W
        stress[0], tangent[0] = -S3 + self.S * math.atan(x), self.S / (1.0 + x * x) * dx
        if abs(x) > 3 and self.beyond == "stiff":
            stress[0] += 1e3 * self.S * (x - math.copysign(3.0, x))
            tangent[0] += 1e3 * self.S * dx
        return stress, tangent

    def trial(self, dstrain):
        x = (self.strain[0] + dstrain[0] + (self.strain[1] + dstrain[1]) ** 2 / 0.05) / self.W
        if abs(x) > 3 and self.beyond == "fail":
            raise ConvergenceError(f"x = {x:.3g} beyond 3", residual=math.inf)
        return super().trial(dstrain)


@pytest.mark.parametrize("beyond", ["fail", "stiff"])
def test_line_search_halves_corrections_that_fail_a_point_or_blow_up_the_residual(tmp_path, beyond):
    """Plain Newton (line_search=0) cannot do the 1 % step of Arctan: the correction from x = 2
    reaches x = -3.5, where a point fails (the step is cut back) or the unbalanced force grows 490 times
    (then Newton diverges and the step is cut back). With the line search the correction is
    halved once (to x = -0.77) and the step converges without a cutback, to the same state as the
    cut-back run: lateral equilibrium, ε_xx = -ε_yy²/0.05."""
    from yade_fe2.curves import read_curve

    kw = dict(axial_strain=0.01, steps=1, mesh="1x1", smooth=True, vtk=False, hdf5=False, plots=False,
              save_cells="none")
    Arctan.beyond = beyond
    try:
        plain = run_biaxial(str(tmp_path / "plain"), factory=Arctan, **kw)  # line_search=0, the default
        out = run_biaxial(str(tmp_path / "search"), factory=Arctan, line_search=4, **kw)
    finally:
        Arctan.beyond = "fail"
    assert plain["cutbacks"] >= 1 and plain["backtracks"] == 0
    assert out["cutbacks"] == 0 and out["backtracks"] == 1
    a, b = read_curve(str(tmp_path / "search" / "curve.csv")), read_curve(str(tmp_path / "plain" / "curve.csv"))
    assert a["residual"][-1] <= 1e-6
    np.testing.assert_allclose(a["sxx"], -S3, rtol=1e-5)
    np.testing.assert_allclose(a["exx"][-1], -0.01 ** 2 / 0.05, rtol=1e-4)
    np.testing.assert_allclose([a["exx"][-1], a["syy"][-1]], [b["exx"][-1], b["syy"][-1]], rtol=1e-4)


def test_max_strain_change_scales_a_correction_that_would_leave_the_law(tmp_path):
    """The same overshoot of Arctan (a correction of 5.5e-3 in ε_xx, from x = 2 to -3.5, where a
    point fails) in a step that cannot be cut back (max_cutbacks = 0: the only sub-step is the
    smallest): the run stops with the default cap (1e-2, the correction untouched); with
    max_strain_change = 2e-3 the correction is scaled to x = 0 and the step converges, to the
    lateral equilibrium of a run that may cut back. The cap never acts above the smallest
    sub-step: that run cuts back as before, with no correction scaled."""
    from yade_fe2.curves import read_curve

    kw = dict(axial_strain=0.01, steps=1, mesh="1x1", smooth=True, vtk=False, hdf5=False, plots=False,
              save_cells="none")
    with pytest.raises(ConvergenceError, match="after 0 cutbacks"):
        run_biaxial(str(tmp_path / "stop"), factory=Arctan, max_cutbacks=0, **kw)
    plain = run_biaxial(str(tmp_path / "plain"), factory=Arctan, max_strain_change=2e-3, **kw)
    capped = run_biaxial(str(tmp_path / "capped"), factory=Arctan, max_strain_change=2e-3, max_cutbacks=0, **kw)
    assert plain["cutbacks"] >= 1 and plain["capped_corrections"] == 0
    assert capped["cutbacks"] == 0 and capped["capped_corrections"] >= 1
    a, b = read_curve(str(tmp_path / "capped" / "curve.csv")), read_curve(str(tmp_path / "plain" / "curve.csv"))
    assert a["residual"][-1] <= 1e-6
    np.testing.assert_allclose(a["sxx"], -S3, rtol=1e-5)
    np.testing.assert_allclose([a["exx"][-1], a["syy"][-1]], [b["exx"][-1], b["syy"][-1]], rtol=1e-4)
    with pytest.raises(InputError, match="max_strain_change"):
        run_biaxial(str(tmp_path / "bad"), factory=Arctan, max_strain_change=0.0, **kw)


def test_point_sets_roll_back_to_their_snapshot():
    """snapshot() keeps the committed laws; rollback() returns to them after further commits."""
    from yade_fe2.fe2.points import ProcessPoints

    for points in (SerialPoints(HyperbolicFactory(S3), 4), ProcessPoints(HyperbolicFactory(S3), 4, workers=2)):
        with points:
            d = np.tile([1e-3, -2e-3, 5e-4], (4, 1))
            points.trial(d)
            points.commit()
            kept = points.stress.copy()
            points.snapshot()
            points.trial(d)
            points.commit()
            assert not np.allclose(points.stress, kept)
            points.rollback()
            np.testing.assert_array_equal(points.stress, kept)
            again, _ = points.trial(d)
            points.commit()
            np.testing.assert_array_equal(again, points.stress)


class Noisy(HyperbolicElastic):
    """A law with a tiny stress discontinuity everywhere (σ_xx ± 1e-5 σ3 flipping with ε_xx every
    1e-7): like cells settling in one of several nearby equilibria, it leaves a noise floor on
    the macro residual that Newton cannot go below."""

    def __init__(self, point):
        super().__init__(4.8e7, 1.9e7, 1e20, stress0=isotropic_stress(S3))

    def response(self, strain):
        stress, tangent = super().response(strain)
        flip = 1.0 if math.floor(strain[0] / 1e-7) % 2 else -1.0
        return stress + 1e-5 * S3 * flip * np.array([1.0, 0.0, 0.0]), tangent


def test_accept_tol_takes_stalled_iterates_below_it_and_reports_them(tmp_path):
    kw = dict(factory=Noisy, axial_strain=0.002, steps=2, mesh="1x2", vtk=False, hdf5=False, plots=False,
              save_cells="none", max_cutbacks=1)
    with pytest.raises(ConvergenceError, match="Newton stagnates|Newton is diverging|did not converge"):
        run_biaxial(str(tmp_path / "strict"), **kw)
    out = run_biaxial(str(tmp_path / "loose"), accept_tol=1e-4, **kw)
    assert out["loose_steps"] >= 1 and out["cutbacks"] == 0
    from yade_fe2.curves import read_curve

    c = read_curve(str(tmp_path / "loose" / "curve.csv"))
    assert len(c["residual"]) == 3
    assert np.all(c["residual"][1:] <= 1e-4) and np.any(c["residual"][1:] > 1e-6)
    with pytest.raises(InputError, match="accept_tol"):
        run_biaxial(str(tmp_path / "bad"), accept_tol=1e-8, **kw)


def test_accept_tol_solves_the_best_iterate_again_when_the_last_is_above_it(tmp_path, caplog):
    """Here (found by scanning) Newton stalls at step 1 with its last iterate above 1e-5 and an
    earlier one below: that one is solved again and accepted at its new residual."""
    import logging

    caplog.set_level(logging.INFO, logger="yade_fe2.fe2")
    out = run_biaxial(str(tmp_path), factory=Noisy, axial_strain=0.002, steps=4, mesh="1x2", vtk=False,
                      hdf5=False, plots=False, save_cells="none", max_cutbacks=1, accept_tol=1e-5)
    again = [r.getMessage() for r in caplog.records if "best iterate again" in r.getMessage()]
    assert again and out["loose_steps"] >= 1 and out["cutbacks"] == 0
    assert float(again[0].rsplit(" ", 1)[1]) <= 1e-5


class Fickle(HyperbolicElastic):
    """σ_xx off by ±1e-3 σ3, the sign flipping with every trial since the last commit: a law
    whose trial depends on the trials before it (as a GEM cell's does, through its predictor),
    on which Newton stalls."""

    def __init__(self, point):
        super().__init__(4.8e7, 1.9e7, S3, stress0=isotropic_stress(S3))
        self.trials = 0

    def trial(self, dstrain):
        self.trials += 1
        return super().trial(dstrain)

    def response(self, strain):
        stress, tangent = super().response(strain)
        return stress + 1e-3 * S3 * (-1) ** self.trials * np.array([1.0, 0.0, 0.0]), tangent

    def commit(self):
        super().commit()
        self.trials = 0


class KeepingFickle(Fickle):
    """Fickle that can keep a trial and restore it (the optional law protocol)."""

    def keep(self):
        self._kept = (self._trial, self.trials)

    def restore(self):
        self._trial, self.trials = self._kept


def test_the_best_iterate_is_restored_where_the_laws_keep_it(tmp_path, caplog):
    """At λ = 0.25 Newton stalls with its first iterate (8.3e-5) below follow_tol (1e-3) and
    the last ones above. Solved again, Fickle's best iterate lands above follow_tol (another
    trial count) and the sub-step is cut; restored, it is the same state, and the points follow
    from it. The same with the points in workers."""
    import logging

    from yade_fe2.curves import read_curve

    caplog.set_level(logging.INFO, logger="yade_fe2.fe2")
    kw = dict(axial_strain=0.004, steps=2, mesh="1x2", vtk=False, hdf5=False, plots=False, save_cells="none",
              max_cutbacks=2)

    def messages():
        out = [r.getMessage() for r in caplog.records]
        caplog.clear()
        return out

    run_biaxial(str(tmp_path / "again"), factory=Fickle, **kw)
    again = [m for m in messages() if "best iterate" in m]
    assert again and all("again" in m for m in again)
    assert float(again[0].rsplit(" ", 1)[1]) > 1e-3
    run_biaxial(str(tmp_path / "kept"), factory=KeepingFickle, **kw)
    log = messages()
    kept = [k for k, m in enumerate(log) if "best iterate" in m]
    assert kept and all("restored" in log[k] for k in kept)
    best = log[kept[0]].rsplit(" ", 1)[1]
    assert float(best) < 1e-3 and log[kept[0] + 1].endswith(f"follow the iterates from residual {best}")
    c = read_curve(str(tmp_path / "kept" / "curve.csv"))
    assert np.all(c["residual"][1:] <= 1e-6)
    run_biaxial(str(tmp_path / "workers"), factory=KeepingFickle, mode="processes", workers=2, **kw)
    assert [m for m in messages() if "best iterate" in m] == [log[k] for k in kept]
    w = read_curve(str(tmp_path / "workers" / "curve.csv"))
    for name in ("sxx", "syy", "ev", "iterations"):
        np.testing.assert_array_equal(w[name], c[name])


class CellLaw(HyperbolicElastic):
    """A test law carrying a (dummy) cell, for the micro-output hook."""

    def __init__(self, point):
        super().__init__(4.8e7, 1.9e7, S3, stress0=isotropic_stress(S3))
        self.cell = Cell(hsize=np.eye(2) * 1e-3, centres=[[0.0, 0.0]], radii=[float(point + 1) * 1e-5])


def test_outputs_and_cell_snapshots(tmp_path):
    out = str(tmp_path)
    s = run_biaxial(out, factory=CellLaw, sigma3=S3, axial_strain=0.01, steps=2, mesh="2x4",
                    element="q8", plot_every=2)
    for name in ("curve.csv", "mesh.pvd", "points.pvd", "vtk/mesh_0002.vtu", "vtk/points_0002.vtu",
                 "results.h5", "curve.png", "mesh.png", "gamma_max.png", "checkpoint.pkl"):
        assert os.path.getsize(os.path.join(out, name)) > 0, name
    centre = s["cells_saved"][0]
    saved = Cell.load(os.path.join(out, "cells", f"point_{centre:05d}_step_0002.npz"))
    assert saved.radii[0] == pytest.approx((centre + 1) * 1e-5)
    import h5py

    from yade_fe2.fe2.output import read_vtu

    vtu = read_vtu(os.path.join(out, "vtk", "mesh_0002.vtu"))
    with h5py.File(os.path.join(out, "results.h5")) as f:
        u = f["steps/000002/u"][()]
        gmax = f["steps/000002/gamma_max"][()]
    assert np.all(vtu["types"] == 23) and vtu["connectivity"].size == 8 * 8
    assert np.array_equal(vtu["displacement"][:, :2], u.reshape(-1, 2))
    assert vtu["gamma_max"].shape == (8,) and vtu["gamma_max"].max() <= gmax.max()
    assert "void_ratio" in vtu and vtu["stress"].shape == (8, 3)
    gp = read_vtu(os.path.join(out, "vtk", "points_0002.vtu"))
    assert np.array_equal(gp["gamma_max"], gmax)
    assert open(os.path.join(out, "mesh.pvd")).read().count("<DataSet") == 3
    assert os.path.getsize(os.path.join(out, "ellipticity.png")) > 0
    # a hyperbolic-elastic law softens in shear but stays elliptic; the log is the HDF5 tangents' test
    with h5py.File(os.path.join(out, "results.h5")) as f:
        tangents = [f[f"steps/{k:06d}/tangent"][()] for k in range(3)]
        assert np.array_equal(f["steps/000002/ellipticity"][()], gp["ellipticity"])
    log = np.genfromtxt(os.path.join(out, "localization.csv"), delimiter=",", names=True)
    mins = [ellipticity(C).indicator.min() for C in tangents]
    assert np.allclose(log["min_ellipticity"], mins, rtol=1e-12) and np.all(log["lost_fraction"] == 0)
    assert 0 < mins[2] < mins[1] < mins[0] and s["ellipticity_lost_step"] is None


class NonElliptic(LinearElastic):
    """A linear law whose (cubic) stiffness admits bands at ±45° (``C12 > C11``)."""

    def __init__(self, point):
        super().__init__(E, NU, isotropic_stress(S3))
        self.stiffness = np.array([[3.0, 3.5, 0.0], [3.5, 3.0, 0.0], [0.0, 0.0, 0.5]]) * 1e7


def test_loss_of_ellipticity_is_reported_where_and_at_which_angle(tmp_path):
    s = run_biaxial(str(tmp_path), factory=NonElliptic, sigma3=S3, axial_strain=0.001, steps=1, mesh="1x2",
                    vtk=False, hdf5=False, plots=False, save_cells="none")
    assert s["ellipticity_lost_step"] == 0 and s["ellipticity_lost_axial_strain"] == 0
    assert s["band_angle_at_loss"] == pytest.approx(45.0, abs=1e-9) and s["max_lost_fraction"] == 1.0


class Slack(LinearElastic):
    """A point without stiffness: it keeps its initial stress whatever its strain (zero tangent),
    as a GEM cell whose grains have come apart keeps its zero stress."""

    def trial(self, dstrain):
        self._trial = (self.strain + np.asarray(dstrain, float).reshape(3), self.stress.copy())
        return self.stress.copy(), np.zeros((3, 3))


SLACK = 5  # element 1, its second Gauss point


def slack_at_one_point(point):
    return (Slack if point == SLACK else LinearElastic)(E, NU, isotropic_stress(S3))


def test_points_without_stiffness_are_reported_and_the_rest_holds(tmp_path, caplog):
    case = BiaxialCase(sigma3=S3, axial_strain=0.01, steps=2, mesh="2x4")
    s = run_biaxial(str(tmp_path), factory=slack_at_one_point, case=case, vtk=False, hdf5=False,
                    plots=False, save_cells="none")
    assert s["no_stiffness_steps"] == 3 and s["max_no_stiffness_points"] == 1  # steps 0, 1, 2
    assert s["no_stiffness_first_axial_strain"] == 0.0
    assert sum("without stiffness (zero tangent: point(s) 5)" in r.getMessage() for r in caplog.records) == 3
    log = np.genfromtxt(os.path.join(tmp_path, "localization.csv"), delimiter=",", names=True)
    model, top = biaxial_model(case)
    share = model.point_volumes[SLACK] / model.point_volumes.sum()
    assert np.all(log["no_stiffness_points"] == 1) and np.allclose(log["no_stiffness_fraction"], share)
    # a zero tangent admits no band direction: it counts as lost, not in the band angle
    assert np.allclose(log["lost_fraction"], share) and np.all(np.isnan(log["mean_band_angle_lost"]))
    # the other points hold the specimen: a plain scikit-fem solve with that Gauss point's
    # stiffness set to zero gives the same displacement and top reaction
    from skfem.helpers import ddot, eye, sym_grad, trace

    lam, mu = lame_parameters(E, NU)
    mesh = skfem.MeshQuad.init_tensor(np.linspace(0, case.width, 3), np.linspace(0, case.height, 5))
    basis = skfem.Basis(mesh, skfem.ElementVector(skfem.ElementQuad1()), intorder=2)
    mask = np.ones(basis.X.shape[1] * mesh.nelements)
    mask[SLACK] = 0.0

    @skfem.BilinearForm
    def weighted(u, v, w):
        e = sym_grad(u)
        return w.mask * ddot(2 * mu * e + lam * eye(trace(e), 2), sym_grad(v))

    K = weighted.assemble(basis, mask=mask.reshape(mesh.nelements, -1))
    dofs_top = basis.get_dofs(lambda x: np.isclose(x[1], case.height))
    D = np.concatenate([dofs_top.all(), basis.get_dofs(lambda x: np.isclose(x[1], 0.0)).all()])
    x = np.zeros(basis.N)
    x[dofs_top.all("u^2")] = -case.axial_strain * case.height
    u = skfem.solve(*skfem.condense(K, np.zeros(basis.N), x=x, D=D))
    curve = np.genfromtxt(os.path.join(tmp_path, "curve.csv"), delimiter=",", names=True)
    P = -S3 * case.width + (K @ u)[dofs_top.all("u^2")].sum()
    assert curve["syy"][-1] == pytest.approx(P / case.width, rel=1e-10)
    assert curve["syy"][1] - curve["syy"][0] == pytest.approx((curve["syy"][2] - curve["syy"][0]) / 2, rel=1e-10)
    assert curve["ev"][-1] == pytest.approx(1 - model.area(u) / model.area(), rel=1e-10)


@pytest.mark.parametrize("kwargs, message", [
    (dict(mesh="4"), "NXxNY"),
    (dict(mesh="0x8"), "at least one element"),
    (dict(mesh="ax8"), "NXxNY"),
    (dict(sigma3=-2e5), "sigma3"),
    (dict(sigma3=0.0), "sigma3"),
    (dict(steps=0), "steps must be an integer >= 1"),
    (dict(steps=2.5), "steps must be an integer >= 1"),
    (dict(element="q5"), "unknown element 'q5'"),
    (dict(axial_strain=-0.01), "axial_strain"),
])
def test_bad_input_raises_input_error(tmp_path, kwargs, message):
    with pytest.raises(InputError, match=message):
        run_biaxial(str(tmp_path), law="toy", **kwargs)


def test_bad_input_other(tmp_path):
    with pytest.raises(InputError, match="unknown law"):
        run_biaxial(str(tmp_path), law="plastic")
    with pytest.raises(InputError, match="unknown element"):
        Model(skfem.MeshQuad(), "p2")
    with pytest.raises(InputError, match="MeshQuad"):
        Model(skfem.MeshTri(), "q4")
    assert parse_mesh("16x32") == (16, 32)
    # a folder holding a run is not silently overwritten; a resume with other parameters is refused
    kw = dict(law="toy", steps=1, mesh="1x2", vtk=False, hdf5=False, plots=False)
    run_biaxial(str(tmp_path), **kw)
    with pytest.raises(InputError, match="already holds a run"):
        run_biaxial(str(tmp_path), **kw)
    with pytest.raises(InputError, match="other parameters.*sigma3"):
        run_biaxial(str(tmp_path), resume=True, **dict(kw, sigma3=3e5))
    with pytest.raises(InputError, match="other parameters.*grow_after"):
        run_biaxial(str(tmp_path), resume=True, grow_after=2, **kw)  # it changes the path
    # the command line reports them as errors, exit code 2
    assert cli.main(["fe2", "biaxial", "--law", "toy", "--mesh", "4by8", "--out", str(tmp_path / "x")]) == 2
    assert cli.main(["fe2", "biaxial", "--law", "toy", "--sigma3", "-1", "--out", str(tmp_path / "x")]) == 2
    assert cli.main(["fe2", "biaxial", "--law", "toy", "--grow-after", "-1", "--out", str(tmp_path / "x")]) == 2
    # settings of the GEM cells' solver: checked before any cell is made
    with pytest.raises(InputError, match="settings of GEM cells"):
        run_biaxial(str(tmp_path / "y"), law="toy", cell_options={"path_first": True})
    with pytest.raises(InputError, match="cell options.*unexpected keyword"):
        law_factory("gem", S3, cell_options={"no_such_option": 1})
    assert law_factory("gem", S3, cell_options={"path_first": True}).options == {"options": {"path_first": True}}
    for bad in ("no_such_option=1", "max_iter=lots", "path_first=maybe", "tol=2"):
        assert cli.main(["fe2", "biaxial", "--cell-option", bad, "--out", str(tmp_path / "x")]) == 2


def test_point_set_protocol_errors():
    with pytest.raises(InputError, match="has no trial"):
        SerialPoints(lambda i: object(), 2)
    pts = SerialPoints(ElasticFactory(S3), 2)
    with pytest.raises(ValueError, match="shape"):
        pts.trial(np.zeros((3, 3)))


def test_docstring_examples():
    import doctest

    from yade_fe2.fe2 import driver, model

    for module in (driver, model):
        assert doctest.testmod(module).failed == 0

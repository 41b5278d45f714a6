"""The strip-footing case: agreement with plain scikit-fem, the initial state, resume, GEM cells
end to end from the command line, bad input."""
import json
import math
import os

import numpy as np
import pytest
import skfem
from skfem.models.elasticity import lame_parameters, linear_elasticity

from yade_fe2 import cli
from yade_fe2.curves import read_curve
from yade_fe2.errors import InputError
from yade_fe2.fe2 import ElasticFactory, HyperbolicFactory, run_problem
from yade_fe2.fe2.footing import FootingCase, footing_model, prandtl_nq, run_footing

E, NU, P0 = 5.0e7, 0.3, 2.0e5


def plain_elastic_footing(case):
    """The same footing as a plain scikit-fem linear elasticity solve of the increment from the
    isotropic state: the displacements, and the footing pressure ``p0 - (K u)_footing / B``."""
    B, L, H = case.half_width, case.width, case.depth
    mesh = skfem.MeshQuad.init_tensor(case.x_nodes(), np.linspace(0, H, case.mesh[1] + 1))
    elem = {"q4": skfem.ElementQuad1(), "q8": skfem.ElementQuadS2(), "q9": skfem.ElementQuad2()}[case.element]
    basis = skfem.Basis(mesh, skfem.ElementVector(elem), intorder=2 if case.element == "q4" else 4)
    K = linear_elasticity(*lame_parameters(E, NU)).assemble(basis)
    foot = basis.get_dofs(lambda x: np.isclose(x[1], H) & (x[0] < B))
    sides = basis.get_dofs(lambda x: np.isclose(x[0], 0.0) | np.isclose(x[0], L))
    D = [basis.get_dofs(lambda x: np.isclose(x[1], 0.0)).all(), sides.all("u^1"), foot.all("u^2")]
    if not case.smooth:
        D.append(foot.all("u^1"))
    x = np.zeros(basis.N)
    x[foot.all("u^2")] = -case.settlement * B
    u = skfem.solve(*skfem.condense(K, np.zeros(basis.N), x=x, D=np.unique(np.concatenate(D))))
    return u, P0 - (K @ u)[foot.all("u^2")].sum() / B, foot.all("u^2")


@pytest.mark.parametrize("element,smooth", [("q4", False), ("q8", True), ("q9", False)])
def test_elastic_footing_matches_plain_scikit_fem(tmp_path, element, smooth):
    case = FootingCase(surcharge=P0, settlement=0.02, steps=1, mesh="5x3", element=element, smooth=smooth)
    model, foot = footing_model(case)
    u_ref, q_ref, foot_ref = plain_elastic_footing(case)
    assert np.array_equal(foot, foot_ref)
    solver = run_problem(model, ElasticFactory(P0, E, NU), 1)
    assert np.abs(solver.u - u_ref).max() <= 1e-12 * np.abs(u_ref).max()
    summary = run_footing(str(tmp_path), case, factory=ElasticFactory(P0, E, NU), vtk=False, plots=False,
                          save_cells="none")
    assert summary["peak_footing_pressure"] == pytest.approx(q_ref, rel=1e-11)
    curve = read_curve(os.path.join(tmp_path, "curve.csv"))
    assert curve["footing_pressure"][0] == pytest.approx(P0, rel=1e-12)   # the isotropic start
    assert curve["settlement_ratio"][-1] == pytest.approx(case.settlement, rel=1e-14)
    assert curve["pressure_ratio"][-1] == pytest.approx(q_ref / P0, rel=1e-11)


def test_rough_footing_carries_more_than_a_smooth_one(tmp_path):
    kw = dict(surcharge=P0, settlement=0.02, steps=1, mesh="5x3")
    rough = run_footing(str(tmp_path / "r"), FootingCase(**kw), factory=ElasticFactory(P0, E, NU), vtk=False,
                        plots=False, hdf5=False, save_cells="none")
    smooth = run_footing(str(tmp_path / "s"), FootingCase(smooth=True, **kw), factory=ElasticFactory(P0, E, NU),
                         vtk=False, plots=False, hdf5=False, save_cells="none")
    assert rough["peak_footing_pressure"] > smooth["peak_footing_pressure"] > P0


def test_footing_stopped_and_resumed_gives_the_same_curve(tmp_path):
    kw = dict(factory=HyperbolicFactory(P0), surcharge=P0, settlement=0.05, steps=4, mesh="4x2",
              vtk=False, plots=False, save_cells="none")
    ref = run_footing(str(tmp_path / "ref"), **kw)
    assert ref["newton_iterations"] > ref["steps"]          # a nonlinear law: Newton does work

    class Stop(Exception):
        pass

    def stop_after_second(step, total, rec):
        if step == 2:
            raise Stop

    out = str(tmp_path / "stopped")
    with pytest.raises(Stop):
        run_footing(out, progress=stop_after_second, **kw)
    again = run_footing(out, resume=True, **kw)
    assert again["resumed"]
    a = read_curve(os.path.join(tmp_path, "ref", "curve.csv"))
    b = read_curve(os.path.join(out, "curve.csv"))
    for col in ("step", "settlement", "footing_pressure", "iterations", "residual"):
        assert np.array_equal(a[col], b[col]), col
    # the hyperbolic law softens: each step adds less pressure than the one before
    dq = np.diff(a["footing_pressure"])
    assert np.all(dq > 0) and np.all(np.diff(dq) < 0)


def test_gem_footing_from_the_command_line(tmp_path, capsys):
    out = str(tmp_path / "f")
    argv = ["fe2", "footing", "--law", "gem", "--grains", "30", "--mesh", "2x1", "--steps", "2",
            "--settlement", "0.01", "--out", out, "--quiet", "--json"]
    assert cli.main(argv) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["points"] == 8 and summary["steps"] == 2 and summary["cutbacks"] == 0
    curve = read_curve(os.path.join(out, "curve.csv"))
    # cells consolidated to the surcharge: the footing starts at p0, to the cells' tolerance
    assert curve["footing_pressure"][0] == pytest.approx(P0, rel=1e-6)
    assert np.all(np.diff(curve["footing_pressure"]) > 0)
    assert np.all(curve["residual"][1:] <= 1e-6)
    assert summary["peak_pressure_ratio"] == pytest.approx(curve["pressure_ratio"][-1], rel=1e-12)
    assert np.all(curve["coordination"] > 3.0)
    for name in ("curve.png", "mesh.png", "mesh.pvd", "results.h5", "localization.csv", "newton.log"):
        assert os.path.getsize(os.path.join(out, name)) > 0
    assert len(os.listdir(os.path.join(out, "cells"))) == 3   # the edge point's cell, steps 0–2
    assert cli.main(argv) == 2                                # a second run into the same folder
    assert "already holds a run" in capsys.readouterr().err


def test_prandtl_bearing_capacity_factor():
    assert prandtl_nq(0.0) == pytest.approx(1.0, rel=1e-15)
    assert prandtl_nq(30.0) == pytest.approx(18.401, rel=1e-4)     # the tabulated N_q
    assert prandtl_nq(30.0) == pytest.approx(math.exp(math.pi / math.sqrt(3)) * 3.0, rel=1e-14)


@pytest.mark.parametrize("kw,match", [
    (dict(half_width=0.06), "half-width"),
    (dict(settlement=0.0), "settlement"),
    (dict(settlement=1.5), "settlement"),
    (dict(mesh="1x4"), "at least 2 elements"),
    (dict(surcharge=-1.0), "surcharge"),
    (dict(depth=float("nan")), "depth"),
])
def test_bad_footing_input_says_what_is_wrong(kw, match):
    with pytest.raises(InputError, match=match):
        FootingCase(**kw)

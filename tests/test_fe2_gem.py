"""FE² with GEM cells: the homogeneous patch test against the single-cell drained biaxial test."""
import os

import numpy as np
import pytest

from yade_fe2.curves import read_curve
from yade_fe2.fe2 import run_biaxial
from yade_fe2.fe2.biaxial import GemFactory
from yade_fe2.fe2.solver import no_stiffness
from yade_fe2.localization import ellipticity

S3 = 2.0e5


def test_gem_patch_equals_single_cell_drained_biaxial(tmp_path):
    """Smooth platens make the deformation uniform: with identical GEM cells every Gauss point
    and the whole specimen must follow the cell's own drained biaxial test, solved by GEM's
    mixed control (σxx and σxy held inside the cell solver, no macro mesh)."""
    steps, strain = 3, 0.003
    factory = GemFactory(S3, grains=30, seed=1)
    summary = run_biaxial(str(tmp_path), factory=factory, sigma3=S3, axial_strain=strain, steps=steps,
                          mesh="1x1", element="q4", smooth=True, tol=1e-10, vtk=False, plots=False,
                          save_cells="none")
    assert summary["steps"] == steps and summary["points"] == 4

    gem = GemFactory(S3, grains=30, seed=1)(0).gem        # the same cell, consolidated alike
    held = np.array(gem.stress)
    ref, ref_tangent = [held.copy()], []
    for _ in range(steps):
        r = gem.step([0.0, -strain / steps, 0.0], stress_mask=(True, False, True), target=held)
        assert r.residual < 1e-8
        ref.append(np.array(r.stress))
        ref_tangent.append(np.array(r.tangent))
    ref = np.array(ref)

    curve = read_curve(os.path.join(tmp_path, "curve.csv"))
    print("max rel diff syy, sxx:", np.abs(curve["syy"] / ref[:, 1] - 1).max(), np.abs(curve["sxx"] / ref[:, 0] - 1).max())
    np.testing.assert_allclose(curve["eyy"], -strain * np.arange(steps + 1) / steps, atol=1e-14)
    # measured: 4e-13 (σyy) and 1e-12 (σxx)
    np.testing.assert_allclose(curve["syy"], ref[:, 1], rtol=1e-9)
    np.testing.assert_allclose(curve["sxx"], ref[:, 0], rtol=1e-9)
    assert np.all(np.diff(-curve["syy"]) > 0)              # loading: the axial stress grows
    import h5py

    with h5py.File(os.path.join(tmp_path, "results.h5")) as f:
        stress = f["steps"][f"{steps:06d}"]["stress"][()]
        tangents = [f["steps"][f"{k:06d}"]["tangent"][()] for k in range(1, steps + 1)]
        indicators = [f["steps"][f"{k:06d}"]["ellipticity"][()] for k in range(1, steps + 1)]
    assert np.abs(stress - ref[-1]).max() <= 1e-9 * S3     # the same stress at every point
    # ... and the same tangent (strain-driven FE² trials against the cell's mixed-control steps;
    # measured <= 3e-12), so the same loss-of-ellipticity test as the cell's own
    for C, Cref, ind in zip(tangents, ref_tangent, indicators):
        print("max rel tangent diff:", np.abs(C - Cref).max() / np.abs(Cref).max())
        assert np.abs(C - Cref).max() <= 1e-10 * np.abs(Cref).max()
        assert np.allclose(ind, ellipticity(Cref).indicator, atol=1e-6)


def test_newton_with_gem_tangents_converges_quadratically():
    """Rough platens (non-uniform strains), a stick-dominated first step: the cells' exact
    condensed tangents give the macro Newton quadratic convergence (measured 1.3e-4, 3.6e-11,
    7.7e-15)."""
    from yade_fe2.fe2 import BiaxialCase, biaxial_model, run_problem

    model, _ = biaxial_model(BiaxialCase(sigma3=S3, axial_strain=1e-3, steps=1, mesh="2x4", element="q4"))
    factory = GemFactory(S3, grains=50, seed=1)
    factory.prepare()
    res = run_problem(model, factory, 1, tol=1e-13, max_iter=10).records[-1]["residuals"]
    print("residuals:", " ".join(f"{r:.2e}" for r in res))
    assert 1e-6 < res[0] < 1e-2 and res[-1] < 1e-13 and len(res) <= 4
    assert res[1] <= 10 * res[0] ** 2


GEM_ARGS = ["fe2", "biaxial", "--law", "gem", "--grains", "30", "--heterogeneous", "--seed", "2",
            "--steps", "3", "--mesh", "1x1", "--axial-strain", "0.003", "--no-plots", "--no-vtk",
            "--quiet", "--save-cells", "none"]


def test_gem_serial_processes_mpi_and_resume_bitwise_identical(tmp_path):
    """Heterogeneous GEM cells (a random cell per point): serial, worker processes and MPI give
    the same bits, and a run stopped after a step and resumed ends with the same curve."""
    import subprocess
    import sys

    from test_fe2_parallel import assert_same_run

    from yade_fe2 import cli

    serial, procs, mpi, stopped = (str(tmp_path / n) for n in ("serial", "procs", "mpi", "stopped"))
    assert cli.main(GEM_ARGS + ["--out", serial]) == 0
    assert cli.main(GEM_ARGS + ["--workers", "2", "--out", procs]) == 0
    env = dict(os.environ, OMP_NUM_THREADS="1")
    run = subprocess.run(["mpirun", "--allow-run-as-root", "--oversubscribe", "-n", "2", sys.executable,
                          "-m", "yade_fe2", *GEM_ARGS, "--mpi", "--out", mpi],
                         capture_output=True, text=True, timeout=120, env=env)
    assert run.returncode == 0, run.stderr
    assert_same_run(serial, procs)
    assert_same_run(serial, mpi)

    class Stop(Exception):
        pass

    def stop_after_first(step, total, rec):
        if step == 1:
            raise Stop

    kw = dict(factory=GemFactory(S3, grains=30, seed=2, heterogeneous=True), sigma3=S3, axial_strain=0.003,
              steps=3, mesh="1x1", vtk=False, plots=False, save_cells="none")
    with pytest.raises(Stop):
        run_biaxial(stopped, progress=stop_after_first, **kw)
    from yade_fe2.fe2.checkpoint import load_checkpoint

    assert load_checkpoint(os.path.join(stopped, "checkpoint.pkl"))["solver"]["step"] == 1
    summary = run_biaxial(stopped, resume=True, **kw)
    assert summary["resumed"]
    assert_same_run(serial, stopped)


def test_a_cell_dilated_past_its_loosest_packing_comes_apart_and_is_reported():
    """A cell whose macro strain expands it by 4 % (the loosest point of the 0.4 MPa FE² run of
    validation/ expanded by 5 %) loses every contact: zero stress and tangent, which the macro
    solver reports as a point without stiffness; compressed again, it bears load again."""
    law = GemFactory(S3, grains=30, seed=1)(0)
    before = law.fields()["load_bearing_contacts"]
    s, C = law.trial([0.02, 0.02, 0.0])
    assert before > 30 and np.all(s == 0) and np.all(C == 0)
    law.commit()
    assert law.fields()["load_bearing_contacts"] == 0 and law.fields()["coordination"] == 0
    s2, C2 = law.trial([-0.03, -0.03, 0.0])
    assert s2[0] < -S3 and s2[1] < -S3 and np.abs(C2).max() > 1e6
    assert list(no_stiffness(np.array([C, C2]))) == [True, False]

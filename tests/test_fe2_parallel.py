"""FE² point sets: serial = worker processes = MPI, bitwise; errors cross process boundaries."""
import faulthandler
import os
import subprocess
import sys

import numpy as np
import pytest
from conftest import csv_without_wall_time

from yade_fe2 import cli
from yade_fe2.errors import ConvergenceError
from yade_fe2.fe2 import HyperbolicElastic, HyperbolicFactory
from yade_fe2.fe2.points import ProcessPoints, SerialPoints, WorkerError, partition

ARGS = ["fe2", "biaxial", "--law", "toy", "--heterogeneous", "--seed", "3", "--steps", "4",
        "--mesh", "2x4", "--element", "q8", "--axial-strain", "0.02", "--no-plots", "--quiet",
        "--save-cells", "none"]


def curve_without_wall_time(folder):
    return csv_without_wall_time(os.path.join(folder, "curve.csv"))


def h5_arrays(folder):
    import h5py

    out = {}
    with h5py.File(os.path.join(folder, "results.h5")) as f:
        for step, g in f["steps"].items():
            for name in ("u", "strain", "stress", "reactions"):
                out[step, name] = g[name][()]
            out[step, "residuals"] = g.attrs["residuals"]
    return out


def assert_same_run(a, b):
    assert curve_without_wall_time(a) == curve_without_wall_time(b)  # the text of repr(float)
    ha, hb = h5_arrays(a), h5_arrays(b)
    assert ha.keys() == hb.keys()
    for k in ha:
        assert np.array_equal(ha[k], hb[k]), k


def test_serial_processes_mpi_bitwise_identical(tmp_path):
    serial, procs, mpi = (str(tmp_path / n) for n in ("serial", "procs", "mpi"))
    assert cli.main(ARGS + ["--out", serial]) == 0
    assert cli.main(ARGS + ["--workers", "2", "--out", procs]) == 0
    env = dict(os.environ, OMP_NUM_THREADS="1")
    run = subprocess.run(["mpirun", "--allow-run-as-root", "--oversubscribe", "-n", "2", sys.executable,
                          "-m", "yade_fe2", *ARGS, "--mpi", "--json", "--out", mpi],
                         capture_output=True, text=True, timeout=120, env=env)
    assert run.returncode == 0, run.stderr
    assert run.stdout.count('"peak_deviator"') == 1  # one JSON line, from rank 0
    assert_same_run(serial, procs)
    assert_same_run(serial, mpi)


def test_process_points_match_serial_points():
    n = 13
    factory = HyperbolicFactory(2e5, heterogeneity=0.2, seed=5)
    rng = np.random.default_rng(0)
    d = 1e-3 * rng.standard_normal((n, 3))
    serial = SerialPoints(factory, n)
    s1, c1 = serial.trial(d)
    with ProcessPoints(factory, n, workers=3, start_method="spawn") as procs:
        assert [len(b) for b in procs.blocks] == [len(b) for b in partition(n, 3)]
        s2, c2 = procs.trial(d)
        assert np.array_equal(s1, s2) and np.array_equal(c1, c2)
        procs.commit()
        serial.commit()
        assert np.array_equal(procs.stress, serial.stress)
        f1, f2 = serial.fields(), procs.fields()
        assert f1.keys() == f2.keys() and all(np.array_equal(f1[k], f2[k]) for k in f1)
        states = procs.states()
    restored = SerialPoints(None, n, states=states)  # a checkpoint moves across modes
    assert np.array_equal(restored.trial(d)[0], serial.trial(d)[0])


class Fragile(HyperbolicElastic):
    """Fails (ConvergenceError) at points >= 5 on large increments; kills its process on NaN,
    and aborts it (SIGABRT, as a failed assertion in native code does) on infinity."""

    def __init__(self, point):
        super().__init__(4.8e7, 1.9e7, 2e5, max_dstrain=1e-3 if point >= 5 else 1.0)

    def trial(self, dstrain):
        if np.isnan(dstrain).any():
            os._exit(3)
        if np.isinf(dstrain).any():
            faulthandler.disable()  # pytest's handler would print the worker's whole stack
            os.abort()
        return super().trial(dstrain)


def test_worker_errors_are_reported():
    with ProcessPoints(Fragile, 9, workers=2) as pts:
        with pytest.raises(ConvergenceError, match="point 5: strain increment") as info:
            pts.trial(np.full((9, 3), 2e-3))
        assert info.value.state == {"point": 5}
        pts.trial(np.zeros((9, 3)))  # still usable after a failed trial
        with pytest.raises(WorkerError, match=r"died \(exit code 3\).*checkpoint is intact"):
            pts.trial(np.full((9, 3), np.nan))
    with ProcessPoints(Fragile, 9, workers=2) as pts:
        with pytest.raises(WorkerError, match="killed by SIGABRT"):
            pts.trial(np.full((9, 3), np.inf))
    serial = SerialPoints(Fragile, 9)
    with pytest.raises(ConvergenceError, match="point 5: strain increment"):
        serial.trial(np.full((9, 3), 2e-3))


MPI_FOLLOW = """
import sys
sys.path.insert(0, {tests!r})
from test_fe2_macro import Lock
from yade_fe2.fe2 import run_biaxial
Lock.threshold = {threshold!r}
run_biaxial({out!r}, factory=Lock, mode="mpi", axial_strain=0.01, steps=2, mesh="1x2", smooth=True,
            max_cutbacks=1, vtk=False, hdf5=False, plots=False, save_cells="none")
"""


def test_points_follow_the_iterates_the_same_over_mpi(tmp_path):
    """The points' snapshot, commits while following and (here unused) rollback run on the MPI
    ranks that own them: the run of test_fe2_macro's Lock law that needs following gives the same
    curve under mpirun -n 2 as in one process."""
    from test_fe2_macro import Lock

    from yade_fe2.curves import read_curve
    from yade_fe2.fe2 import run_biaxial

    kw = dict(axial_strain=0.01, steps=2, mesh="1x2", smooth=True, max_cutbacks=1, vtk=False, hdf5=False,
              plots=False, save_cells="none")
    run_biaxial(str(tmp_path / "smooth"), factory=Lock, **kw)
    threshold = float(read_curve(str(tmp_path / "smooth" / "curve.csv"))["exx"][1] - 2e-7)
    Lock.threshold = threshold
    try:
        out = run_biaxial(str(tmp_path / "serial"), factory=Lock, **kw)
    finally:
        Lock.threshold = float("inf")
    assert out["followed_steps"] >= 1
    script = tmp_path / "follow_mpi.py"
    script.write_text(MPI_FOLLOW.format(tests=os.path.dirname(os.path.abspath(__file__)), threshold=threshold,
                                        out=str(tmp_path / "mpi")))
    env = dict(os.environ, OMP_NUM_THREADS="1")
    run = subprocess.run(["mpirun", "--allow-run-as-root", "--oversubscribe", "-n", "2", sys.executable, str(script)],
                         capture_output=True, text=True, timeout=120, env=env)
    assert run.returncode == 0, run.stderr
    assert curve_without_wall_time(str(tmp_path / "serial")) == curve_without_wall_time(str(tmp_path / "mpi"))


class Counting:
    """A law whose trial depends on the trials before it since its last commit (a GEM cell's
    trial starts from its last one); the law of point 5 fails on increments above 1e-3."""

    def __init__(self, point):
        self.point, self.trials, self.stress = point, 0, np.zeros(3)

    def trial(self, dstrain):
        if self.point == 5 and np.abs(dstrain).max() > 1e-3:
            raise ConvergenceError("increment too large", residual=1.0)
        self.trials += 1
        return self.stress + np.asarray(dstrain) + self.trials, np.eye(3)

    def commit(self):
        self.trials = 0

    def fields(self):
        return {"trials": self.trials}


def test_a_failing_point_leaves_every_partition_with_the_same_laws():
    big, small = np.full((9, 3), 2e-3), np.full((9, 3), 5e-4)
    serial = SerialPoints(Counting, 9)
    with ProcessPoints(Counting, 9, workers=3) as procs:  # blocks 0-2, 3-5, 6-8
        for pts in (serial, procs):
            with pytest.raises(ConvergenceError, match="point 5: increment too large"):
                pts.trial(big)
        # every point but the failed one solved the failed trial, in whatever block it lives
        assert np.array_equal(serial.fields()["trials"], procs.fields()["trials"])
        assert list(serial.fields()["trials"]) == [1, 1, 1, 1, 1, 0, 1, 1, 1]
        s1, c1 = serial.trial(small)
        s2, c2 = procs.trial(small)
    assert np.array_equal(s1, s2) and np.array_equal(c1, c2)


def test_the_same_bits_whatever_blas_kernel_runs(tmp_path):
    """The macro solve (KLU) and residual norms do not go through BLAS: OpenBLAS's generic
    kernel (Prescott) and the one it picks for this processor give the same run. With SciPy's
    SuperLU and np.linalg.norm the stress of step 1 differed in its last bit."""
    runs = []
    for coretype in (None, "Prescott"):
        out = str(tmp_path / (coretype or "native"))
        env = dict(os.environ, OMP_NUM_THREADS="1")
        env.pop("OPENBLAS_CORETYPE", None)
        if coretype:
            env["OPENBLAS_CORETYPE"] = coretype
        run = subprocess.run([sys.executable, "-m", "yade_fe2", *ARGS, "--out", out], capture_output=True, text=True,
                             timeout=120, env=env)
        assert run.returncode == 0, run.stderr
        runs.append(out)
    assert_same_run(*runs)

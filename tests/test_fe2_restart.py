"""FE² restart: a run killed with SIGKILL and resumed ends with exactly the uninterrupted curve."""
import os
import signal
import subprocess
import sys
import time

from test_fe2_parallel import assert_same_run

from yade_fe2.fe2 import HyperbolicFactory, run_biaxial  # noqa: F401 (used by eval(FACTORY))
from yade_fe2.fe2.checkpoint import load_checkpoint

STEPS = 12
KW = dict(sigma3=2e5, axial_strain=0.03, steps=STEPS, mesh="2x4", plots=False, save_cells="none")
FACTORY = "HyperbolicFactory(2e5, delay=0.02, heterogeneity=0.1, seed=1)"
SCRIPT = f"""
import sys
from yade_fe2.fe2 import HyperbolicFactory, run_biaxial
run_biaxial(sys.argv[1], factory={FACTORY}, mode=sys.argv[2], workers=2, resume=True, **{KW!r})
"""


def run_until_killed(out, mode, min_step):
    """Start the run in a subprocess and SIGKILL it once its checkpoint reaches ``min_step``."""
    env = dict(os.environ, OMP_NUM_THREADS="1")
    proc = subprocess.Popen([sys.executable, "-c", SCRIPT, out, mode], env=env)
    ck = os.path.join(out, "checkpoint.pkl")
    deadline = time.time() + 60
    while time.time() < deadline:
        if os.path.exists(ck) and load_checkpoint(ck)["solver"]["step"] >= min_step:
            break
        assert proc.poll() is None, "the run ended before it could be killed"
        time.sleep(0.005)
    assert proc.poll() is None, "the run ended before it could be killed"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    step = load_checkpoint(ck)["solver"]["step"]
    assert min_step <= step < STEPS
    return step


def processes_using(path):
    """PIDs whose command line mentions ``path`` (the killed run and its workers)."""
    pids = []
    for pid in filter(str.isdigit, os.listdir("/proc")):
        try:
            with open(f"/proc/{pid}/cmdline", "rb") as f:
                if path.encode() in f.read():
                    pids.append(int(pid))
        except OSError:
            pass
    return pids


def test_kill_and_resume_is_bitwise_identical(tmp_path):
    ref, out = str(tmp_path / "ref"), str(tmp_path / "killed")
    run_biaxial(ref, factory=eval(FACTORY), **KW)
    first = run_until_killed(out, "processes", 3)       # killed with its worker processes
    deadline = time.time() + 10
    while processes_using(out) and time.time() < deadline:  # orphaned workers exit by themselves
        time.sleep(0.1)
    assert not processes_using(out)
    second = run_until_killed(out, "serial", first + 3)  # resumed, killed again
    summary = run_biaxial(out, factory=eval(FACTORY), resume=True, **KW)
    assert summary["resumed"] and second > first
    assert_same_run(ref, out)
    with open(os.path.join(out, "mesh.pvd")) as f:
        assert f.read().count("<DataSet") == STEPS + 1

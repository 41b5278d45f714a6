"""The set of all Gauss-point laws of a macro model: serial, worker processes, or MPI ranks.

Points are independent within a Newton iteration. A point set *owns* its laws: they are built
where they live (in the worker process or on the MPI rank) from a picklable factory
``factory(point_index) -> PointLaw``, and only strain increments go in and stresses and tangents
come out. Every implementation gives bitwise the same results, because each law computes the
same thing wherever it lives, every point solves every trial (also one in which another point
fails) and the results are gathered in point order.

The common interface (:class:`PointSet`)::

    stress, tangent = points.trial(dstrain)   # (n, 3) in; (n, 3), (n, 3, 3) out
    points.commit()
    points.snapshot(); points.rollback()      # keep the committed laws; return to them
    points.stress                             # committed stress (n, 3)
    points.fields()                           # {name: (n,) array}, NaN where a law lacks it
    points.states()                           # [bytes] one pickled committed law per point
    points.save_cells({point: path})          # law.cell.save(path) where the law lives
    points.close()

``states()`` is what a checkpoint stores; any point set can be rebuilt from it
(``states=...``), whatever the mode and number of workers that wrote it.
"""
from __future__ import annotations

import math
import multiprocessing
import pickle
import signal
import traceback

import numpy as np

from ..errors import ConvergenceError, Fe2Error, InputError

__all__ = [
    "PointSet", "SerialPoints", "ProcessPoints", "MPIPoints", "make_points", "partition",
    "WorkerError",
]


class WorkerError(Fe2Error, RuntimeError):
    """A worker process or MPI rank died or raised an unexpected error."""


def partition(n, parts):
    """Split ``range(n)`` into ``parts`` contiguous blocks of near-equal size (index arrays)."""
    parts = max(1, min(int(parts), max(n, 1)))
    bounds = np.linspace(0, n, parts + 1).round().astype(int)
    return [np.arange(bounds[k], bounds[k + 1]) for k in range(parts)]


# --------------------------------------------------------------------------------------------
# The laws of one block of points, wherever they live
# --------------------------------------------------------------------------------------------
class _Block:
    """The laws of the points ``indices`` (built from the factory or from pickled states)."""

    def __init__(self, indices, factory=None, states=None):
        self.indices = np.asarray(indices, int)
        if states is not None:
            if len(states) != len(self.indices):
                raise InputError(f"{len(states)} saved point states for {len(self.indices)} points")
            self.laws = [pickle.loads(s) for s in states]
        else:
            self.laws = [factory(int(i)) for i in self.indices]
        for i, law in zip(self.indices, self.laws):
            for name in ("trial", "commit", "fields"):
                if not callable(getattr(law, name, None)):
                    raise InputError(f"the law of point {i} ({type(law).__name__}) has no {name}() method")

    def stress(self, _=None):
        return np.array([np.asarray(law.stress, float).reshape(3) for law in self.laws]).reshape(-1, 3)

    def trial(self, dstrain):
        """``("ok", stress, tangent)`` or ``("error", point, message, residual)`` of the first
        point that failed. Every point solves its trial, whatever failed before it: a law's next
        trial can start from its last one (a GEM cell's does), so a point that skipped one would
        go on differently in another partition of the points (serial, processes, MPI)."""
        m = len(self.laws)
        stress = np.empty((m, 3))
        tangent = np.empty((m, 3, 3))
        failed = None
        for k, law in enumerate(self.laws):
            try:
                s, c = law.trial(dstrain[k])
            except ConvergenceError as exc:
                failed = failed or ("error", int(self.indices[k]), str(exc), float(exc.residual))
                continue
            stress[k] = s
            tangent[k] = c
        return failed or ("ok", stress, tangent)

    def commit(self, _=None):
        for law in self.laws:
            law.commit()

    def snapshot(self, _=None):
        self._saved = self.states()

    def rollback(self, _=None):
        self.laws = [pickle.loads(s) for s in self._saved]
        return self.stress()

    def keep(self, _=None):
        """Every law keeps its last trial (``law.keep()``); False, keeping none, where a law
        has no ``keep`` and ``restore``."""
        if not all(callable(getattr(law, "keep", None)) and callable(getattr(law, "restore", None))
                   for law in self.laws):
            return False
        for law in self.laws:
            law.keep()
        return True

    def restore(self, _=None):
        """Every law's kept trial becomes its last one (``law.restore()``)."""
        for law in self.laws:
            law.restore()

    def fields(self, _=None):
        return [law.fields() for law in self.laws]

    def states(self, _=None):
        return [pickle.dumps(law, protocol=pickle.HIGHEST_PROTOCOL) for law in self.laws]

    def save_cells(self, requests):
        """Save ``law.cell`` of the requested points this block owns; returns the points saved."""
        saved = []
        own = {int(i): k for k, i in enumerate(self.indices)}
        for point, path in requests.items():
            k = own.get(int(point))
            if k is None:
                continue
            cell = getattr(self.laws[k], "cell", None)
            if cell is not None and hasattr(cell, "save"):
                cell.save(path)
                saved.append(int(point))
        return saved


def _merge_fields(per_point, n):
    names = sorted({k for d in per_point for k in d})
    out = {name: np.full(n, math.nan) for name in names}
    for i, d in enumerate(per_point):
        for k, v in d.items():
            out[k][i] = float(v)
    return out


def _raise_first_error(results):
    errors = [r for r in results if r[0] == "error"]
    if errors:
        _, point, message, residual = min(errors, key=lambda r: r[1])
        raise ConvergenceError(f"point {point}: {message}", residual=residual, state={"point": point})


class PointSet:
    """Base class: the interface shared by the serial, process and MPI point sets.

    The laws live in blocks of points (one block in this process for a serial set, one per
    worker process or MPI rank); a subclass gives ``n``, ``blocks`` (the point indices of each
    block, in order) and :meth:`_call`, and every operation below runs through it."""

    n: int
    blocks: list
    #: committed stress (n, 3)
    stress: np.ndarray
    #: True where the macro model runs (always, except on MPI ranks other than 0)
    is_root = True

    def _call(self, cmd, args):
        """The :class:`_Block` method ``cmd`` on every block, with ``args`` one per block; the
        blocks' results in order (an exception a block raised is raised here)."""
        raise NotImplementedError

    def trial(self, dstrain):
        """Every law's trial of its strain increment (``dstrain``, ``(n, 3)``, from the committed
        state): ``(stress (n, 3), tangent (n, 3, 3))``. Raises :class:`ConvergenceError` for
        the first point (by index) that failed, after every point has solved its trial."""
        d = self._check(dstrain)
        results = self._call("trial", [d[b] for b in self.blocks])
        _raise_first_error(results)
        stress = np.concatenate([r[1] for r in results]).reshape(-1, 3)
        tangent = np.concatenate([r[2] for r in results]).reshape(-1, 3, 3)
        self._last = stress
        return stress.copy(), tangent

    def commit(self):
        """Every law accepts its last trial."""
        if self._last is None:
            raise RuntimeError("commit() called before a successful trial()")
        self._each("commit")
        self.stress, self._last, self._kept = self._last, None, None

    def snapshot(self):
        """Keep a copy of every committed law (where it lives), for :meth:`rollback`."""
        self._each("snapshot")

    def rollback(self):
        """Return every law to its state at the last :meth:`snapshot`."""
        parts = self._each("rollback")
        self.stress, self._last, self._kept = np.concatenate(parts).reshape(-1, 3), None, None

    def keep(self):
        """Every law keeps its last trial apart from later trials, for :meth:`restore`; False
        (and nothing to restore) where a law cannot (it has no ``keep`` and ``restore``)."""
        self._kept = self._last if all(self._each("keep")) else None
        return self._kept is not None

    def restore(self):
        """Make the trials kept by :meth:`keep` the last ones again: :meth:`commit` accepts
        them. A law's trial can depend on the trials before it (a GEM cell's predictor), so
        this is the kept state itself, not the same strain solved again."""
        if getattr(self, "_kept", None) is None:
            raise RuntimeError("restore() needs a successful keep() since the last commit or rollback")
        self._each("restore")
        self._last = self._kept

    def _each(self, cmd):
        """``cmd`` on every block of laws (no argument); the blocks' results."""
        return self._call(cmd, [None] * len(self.blocks))

    def fields(self):
        """The laws' scalar fields (``law.fields()``) as ``{name: (n,) array}``, NaN where a law
        has no such field."""
        return _merge_fields([d for part in self._each("fields") for d in part], self.n)

    def states(self):
        """Every law pickled, in point order (``states=`` of the constructors restores them)."""
        return [s for part in self._each("states") for s in part]

    def save_cells(self, requests):
        """Save the cells of the points ``requests`` (``{point: path}``); the points saved."""
        return sorted(i for part in self._call("save_cells", [requests] * len(self.blocks)) for i in part)

    def close(self):
        pass

    def _check(self, dstrain):
        d = np.asarray(dstrain, float)
        if d.shape != (self.n, 3):
            raise ValueError(f"dstrain must have shape ({self.n}, 3), got {d.shape}")
        return d

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class SerialPoints(PointSet):
    """All laws in this process."""

    def __init__(self, factory, n, states=None):
        self.n = int(n)
        self.blocks = [np.arange(self.n)]
        self.block = _Block(self.blocks[0], factory, states)
        self.stress = self.block.stress()
        self._last = None

    def _call(self, cmd, args):
        return [getattr(self.block, cmd)(arg) for arg in args]


# --------------------------------------------------------------------------------------------
# Worker processes
# --------------------------------------------------------------------------------------------
def _pack_exception(exc):
    try:
        data = pickle.dumps(exc)
        pickle.loads(data)
    except Exception:
        data = None
    return ("exception", data, f"{type(exc).__name__}: {exc}", traceback.format_exc())


def _unpack_exception(reply, where):
    _, data, text, tb = reply
    if data is not None:
        exc = pickle.loads(data)
        if isinstance(exc, Fe2Error):
            return exc
    return WorkerError(f"{where} raised {text}\n{tb}")


def _worker_main(conn, inherited, factory, indices, states):
    """Loop of a worker process: build the block, then serve commands until 'close'.

    ``inherited`` are the parent's pipe ends a forked child holds copies of; closing them lets
    the worker see EOF when the parent dies. The worker also exits if it is orphaned.
    """
    import os

    for c in inherited:
        c.close()
    parent_pid = os.getppid()
    try:
        block = _Block(indices, factory, states)
        conn.send(("ready", block.stress()))
    except BaseException as exc:  # report, do not hang the parent
        conn.send(_pack_exception(exc))
        conn.close()
        return
    while True:
        try:
            while not conn.poll(1.0):
                if os.getppid() != parent_pid:  # the parent died (killed): stop
                    conn.close()
                    return
            cmd, arg = conn.recv()
        except (EOFError, OSError):
            break
        if cmd == "close":
            break
        try:
            conn.send(("ok", getattr(block, cmd)(arg)))
        except BaseException as exc:
            conn.send(_pack_exception(exc))
    conn.close()


class ProcessPoints(PointSet):
    """Laws distributed over ``workers`` processes, each owning a contiguous block of points.

    Parameters
    ----------
    factory : callable
        Picklable ``factory(point_index) -> PointLaw``, called inside the workers.
    n : int
        Number of points.
    workers : int
        Number of worker processes.
    states : list of bytes, optional
        Pickled laws (from :meth:`states`) to restore instead of calling the factory.
    start_method : str
        ``multiprocessing`` start method (``"fork"``, ``"forkserver"`` or ``"spawn"``). With
        ``spawn`` and ``forkserver`` the factory's class must be importable.
    """

    def __init__(self, factory, n, workers=2, states=None, start_method="fork"):
        self.n = int(n)
        if int(workers) < 1:
            raise InputError(f"workers must be >= 1, got {workers!r}")
        ctx = multiprocessing.get_context(start_method)
        self.blocks = partition(self.n, workers)
        self._conns, self._procs = [], []
        try:
            for b in self.blocks:
                parent, child = ctx.Pipe()
                sub = None if states is None else [states[i] for i in b]
                inherited = self._conns + [parent] if start_method == "fork" else []
                p = ctx.Process(target=_worker_main, args=(child, inherited, factory, b, sub), daemon=True)
                p.start()
                child.close()
                self._conns.append(parent)
                self._procs.append(p)
            replies = [self._recv(k) for k in range(len(self.blocks))]
        except BaseException:
            self.close()
            raise
        self.stress = np.concatenate([r[1] for r in replies]).reshape(-1, 3)
        self._last = None

    def _recv(self, k):
        try:
            reply = self._conns[k].recv()
        except (EOFError, OSError):
            self._procs[k].join(1.0)
            code = self._procs[k].exitcode
            how = f"exit code {code}"
            if code is not None and code < 0:
                name = signal.Signals(-code).name if -code in signal.valid_signals() else f"signal {-code}"
                how = (f"killed by {name}: a crash in native code or the system's out-of-memory "
                       "killer; the worker's own message, if any, is on stderr")
            raise WorkerError(
                f"worker {k} (points {self.blocks[k][0]}..{self.blocks[k][-1]}) died ({how}); "
                "the last checkpoint is intact: fix the cause and resume"
            ) from None
        if reply[0] == "exception":
            raise _unpack_exception(reply, f"worker {k}")
        return reply

    def _call(self, cmd, args):
        for conn, arg in zip(self._conns, args):
            conn.send((cmd, arg))
        return [self._recv(k)[1] for k in range(len(self._conns))]

    def close(self):
        for conn in self._conns:
            try:
                conn.send(("close", None))
            except (OSError, BrokenPipeError):
                pass
        for p in self._procs:
            p.join(5.0)
            if p.is_alive():
                p.terminate()
                p.join(1.0)
        for conn in self._conns:
            conn.close()
        self._conns, self._procs = [], []


# --------------------------------------------------------------------------------------------
# MPI
# --------------------------------------------------------------------------------------------
class MPIPoints(PointSet):
    """Laws distributed over the ranks of an MPI communicator (``mpirun -n K``).

    Collective: every rank constructs it. Rank 0 runs the macro model and calls the methods;
    every other rank must call :meth:`serve` right after construction, which answers rank 0
    until it calls :meth:`close`. Rank 0 owns points too. The factory and the states are taken
    from rank 0 (other ranks may pass ``None``).
    """

    def __init__(self, factory, n, states=None, comm=None):
        if comm is None:
            from mpi4py import MPI

            comm = MPI.COMM_WORLD
        self.comm = comm
        self.rank = comm.Get_rank()
        self.is_root = self.rank == 0
        factory, n, have_states = comm.bcast(
            (factory, int(n), states is not None) if self.is_root else None, root=0
        )
        self.n = n
        self.blocks = partition(n, comm.Get_size())
        while len(self.blocks) < comm.Get_size():  # more ranks than points: idle ranks
            self.blocks.append(np.arange(0))
        mine = None
        if have_states:
            mine = comm.scatter([[states[i] for i in b] for b in self.blocks] if self.is_root else None, root=0)
        try:
            self.block = _Block(self.blocks[self.rank], factory, mine)
            status = ("ready", self.block.stress())
        except BaseException as exc:
            status = _pack_exception(exc)
        statuses = comm.allgather(status)
        for k, st in enumerate(statuses):
            if st[0] == "exception":
                raise _unpack_exception(st, f"MPI rank {k}")
        self.stress = np.concatenate([st[1] for st in statuses]).reshape(-1, 3)
        self._last = None
        self._closed = False

    def _call(self, cmd, args):
        """Run ``cmd`` on every rank (rank 0 only); ``args`` one per rank."""
        self.comm.bcast(cmd, root=0)
        arg = self.comm.scatter(args, root=0)
        out = []
        for k, r in enumerate(self.comm.gather(self._run(cmd, arg), root=0)):
            if r[0] == "exception":
                raise _unpack_exception(r, f"MPI rank {k}")
            out.append(r[1])
        return out

    def _run(self, cmd, arg):
        try:
            return ("ok", getattr(self.block, cmd)(arg))
        except BaseException as exc:
            return _pack_exception(exc)

    def serve(self):
        """On ranks other than 0: answer rank 0's commands until it closes the set."""
        if self.is_root:
            raise RuntimeError("serve() is for MPI ranks other than 0")
        while True:
            cmd = self.comm.bcast(None, root=0)
            if cmd == "close":
                break
            arg = self.comm.scatter(None, root=0)
            self.comm.gather(self._run(cmd, arg), root=0)

    def close(self):
        if self.is_root and not self._closed:
            self.comm.bcast("close", root=0)
        self._closed = True


def make_points(factory, n, mode="serial", workers=1, states=None, comm=None, start_method="fork"):
    """A point set by name: ``"serial"``, ``"processes"`` (``workers`` processes) or ``"mpi"``."""
    if mode == "serial":
        return SerialPoints(factory, n, states)
    if mode == "processes":
        return ProcessPoints(factory, n, workers, states, start_method=start_method)
    if mode == "mpi":
        return MPIPoints(factory, n, states, comm)
    raise InputError(f"unknown point-set mode {mode!r}; use 'serial', 'processes' or 'mpi'")

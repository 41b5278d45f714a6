"""Restart files of FE² runs, written atomically.

A checkpoint is a pickle of a dict ``{"format", "version", "config", "solver", "points",
"observers"}``; ``points`` holds one pickled committed law per Gauss point, so a run can resume
in any mode (serial, processes, MPI) and with any number of workers. It is written to a
temporary file in the same folder, flushed to disk and moved over the old one with
:func:`os.replace`, so a crash at any moment leaves either the previous or the new checkpoint,
never a partial one. Only load checkpoints you wrote: unpickling runs code.
"""
from __future__ import annotations

import os
import pickle

from ..errors import InputError

__all__ = ["save_checkpoint", "load_checkpoint", "atomic_write", "FORMAT", "VERSION"]

FORMAT = "yade-fe2-fe2-checkpoint"
VERSION = 1


def atomic_write(path, data, fsync=False):
    """Write the bytes ``data`` to ``path`` atomically (temporary file + os.replace; with
    ``fsync`` the data are on disk before the rename, surviving a power cut too)."""
    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    tmp = f"{path}.tmp{os.getpid()}"
    with open(tmp, "wb") as f:
        f.write(data)
        if fsync:
            f.flush()
            os.fsync(f.fileno())
    os.replace(tmp, path)


def save_checkpoint(path, payload):
    """Pickle ``payload`` (a dict) to ``path`` atomically, tagged with the format and version."""
    data = dict(payload, format=FORMAT, version=VERSION)
    atomic_write(path, pickle.dumps(data, protocol=pickle.HIGHEST_PROTOCOL), fsync=True)


def load_checkpoint(path):
    """Read a checkpoint written by :func:`save_checkpoint`.

    Raises
    ------
    InputError
        If the file is missing, unreadable, not a checkpoint, or of a newer version.
    """
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise InputError(f"checkpoint {path!r} does not exist")
    try:
        with open(path, "rb") as f:
            data = pickle.load(f)
    except Exception as exc:
        raise InputError(f"checkpoint {path!r} cannot be read ({type(exc).__name__}: {exc})") from exc
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise InputError(f"{path!r} is not a yade-fe2 FE² checkpoint")
    if data.get("version", 0) > VERSION:
        raise InputError(f"{path!r} is checkpoint version {data['version']}; this yade-fe2 reads up to {VERSION}")
    return data

"""Locate and import YADE from Debian's installation.

``/usr/bin/yade`` puts ``/usr/lib/x86_64-linux-gnu/yade-double/py`` (or a similar folder) on
``sys.path`` before importing ``yade``; :func:`import_yade` does the same for plain
``/usr/bin/python3``, and is a no-op inside a running ``yade`` session.

YADE's ``Omega`` makes a temporary folder per process (``/tmp/yade-XXXXXX``) that only the
``yade`` launcher removes (``O.exitNoBacktrace()``); a plain Python process that imports YADE
through :func:`import_yade` removes it at exit instead.
"""
import atexit
import glob
import os
import shutil
import sys

from .errors import YadeNotFoundError

_CANDIDATES = ("/usr/lib/*/yade-double/py", "/usr/lib/*/yade/py", "/usr/local/lib/*/yade*/py")


def yade_library_dirs():
    """Folders holding YADE's Python package, ``$YADE_PY_DIR`` first if set."""
    dirs = [os.environ["YADE_PY_DIR"]] if os.environ.get("YADE_PY_DIR") else []
    for pattern in _CANDIDATES:
        dirs += sorted(glob.glob(pattern))
    return [d for d in dirs if os.path.isfile(os.path.join(d, "yade", "__init__.py"))]


def import_yade():
    """Import YADE and return the ``yade`` module.

    Raises
    ------
    YadeNotFoundError
        If YADE is not installed; the message says how to install it.
    """
    if "yade" in sys.modules and hasattr(sys.modules["yade"], "Omega"):
        return sys.modules["yade"]
    dirs = yade_library_dirs()
    if not dirs:
        raise YadeNotFoundError(
            "YADE's Python libraries were not found (looked in "
            + ", ".join(_CANDIDATES)
            + "). Install them with `apt-get install yade python3-yade` (or run "
            "tools/bootstrap.sh), or set YADE_PY_DIR to the folder that holds yade/__init__.py."
        )
    if dirs[0] not in sys.path:
        sys.path.insert(1, dirs[0])
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    try:
        import yade  # noqa: F401  (registers the wrapper classes)
        import yade.utils  # noqa: F401
    except ImportError as exc:
        raise YadeNotFoundError(
            f"YADE was found in {dirs[0]} but could not be imported: {exc}. It must run on "
            "Debian's /usr/bin/python3 (the interpreter YADE is built for)."
        ) from exc
    _remove_temporary_folder_at_exit(sys.modules["yade"].Omega().tmpFilename())
    return sys.modules["yade"]


def _remove_temporary_folder_at_exit(tmp_filename):
    """Removes the folder of YADE's temporary files (``O.tmpFilename()``'s) when this process
    exits; not in processes forked from it, which share that folder."""
    folder = os.path.dirname(tmp_filename)
    owner = os.getpid()

    def remove():
        if os.getpid() == owner and os.path.isdir(folder):
            shutil.rmtree(folder)

    atexit.register(remove)


def job_tags():
    """The tags of a YADE script's job, from YADE's ``O.tags``: ``description`` (the table
    line's; ``"default"`` in a run without a table, ``yade -n -x script.py``, where yade-batch
    sets none), ``d.id`` (unique across runs) and ``params`` (the table's values, ``""`` without
    one). Read them before anything resets ``Omega``: a packing or a DEM test does."""
    tags = import_yade().Omega().tags
    keys = set(tags.keys())
    return {"description": (tags["description"] if "description" in keys else "") or "default",
            "d.id": tags["d.id"], "params": tags["params"] if "params" in keys else ""}

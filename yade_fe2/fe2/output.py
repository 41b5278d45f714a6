"""Outputs of FE² runs, written as the run goes: VTK series for ParaView, HDF5, PNG plots and
snapshots of GEM cells.

Each writer is an *observer* of :class:`~yade_fe2.fe2.solver.Solver`: ``start(solver, state)``
(``state`` is what its ``state()`` returned at the checkpoint being resumed, or None;
``solver.resumed`` tells a resumed run from a fresh one), ``record(solver, rec)`` after every converged load step (step 0: the initial state),
``finish(solver)``, and a ``name``. Every file is written through a temporary file and
:func:`os.replace`, so a run killed at any moment leaves readable files; on resume each writer
drops what it wrote after the checkpoint.

Per-point quantities (Gauss points ``p = e * nqp + q``): ``strain``, ``stress`` (Voigt), the
maximum shear strain ``gamma_max = sqrt((exx - eyy)² + gxy²)``, the loss-of-ellipticity test of
the committed tangent (``ellipticity``: ``<= 0`` where the tangent admits a shear band, and its
``band_angle`` in degrees to the x axis; :mod:`yade_fe2.localization`) and the laws' ``fields()``
(``void_ratio``, ``coordination``, ...). Element values are volume-weighted means of their points.
"""
from __future__ import annotations

import base64
import json
import math
import os
import shutil

import numpy as np

from .checkpoint import atomic_write

__all__ = ["VtkSeries", "Hdf5Results", "Plots", "CellSnapshots", "LocalizationLog", "gamma_max", "element_means",
           "write_vtu", "read_vtu", "write_pvd", "RESULTS_FORMAT"]

RESULTS_FORMAT = "yade-fe2-fe2-results"

VTK_VERTEX, VTK_QUAD, VTK_QUADRATIC_QUAD, VTK_BIQUADRATIC_QUAD = 1, 9, 23, 28


def gamma_max(strain):
    """Maximum (engineering) shear strain ``sqrt((exx - eyy)² + gxy²)`` of Voigt strains (..., 3)."""
    e = np.asarray(strain, float)
    return np.hypot(e[..., 0] - e[..., 1], e[..., 2])


def element_means(model, values):
    """Volume-weighted element means of per-point values ``(n_points, ...)``."""
    v = np.asarray(values, float)
    w = model.point_volumes.reshape(model.n_elements, model.n_qp)
    vv = v.reshape(model.n_elements, model.n_qp, *v.shape[1:])
    w = w.reshape(w.shape + (1,) * (vv.ndim - 2))
    return (vv * w).sum(axis=1) / w.sum(axis=1)


def point_quantities(rec):
    """``{name: (n_points,) or (n_points, 3)}``: strain, stress, gamma_max, ellipticity,
    band_angle and the law fields."""
    ell = rec.ellipticity
    out = {"strain": rec.strain, "stress": rec.stress, "gamma_max": gamma_max(rec.strain),
           "ellipticity": ell.indicator, "band_angle": ell.band_angle}
    out.update(rec.fields)
    return out


# ------------------------------------------------------------------------------ VTK
def _b64(arr):
    """VTK XML inline binary: base64 of a UInt64 byte count followed by the raw data."""
    raw = np.ascontiguousarray(arr).tobytes()
    return base64.b64encode(np.uint64(len(raw)).tobytes() + raw).decode()


def _vtk_array(name, values, vtype="Float64", dtype="<f8"):
    a = np.asarray(values).astype(dtype)
    ncomp = 1 if a.ndim == 1 else a.shape[1]
    return (f'<DataArray type="{vtype}" Name="{name}" NumberOfComponents="{ncomp}" format="binary">'
            f"{_b64(a)}</DataArray>")


def write_vtu(path, points, connectivity, offsets, types, point_data=None, cell_data=None):
    """Write a VTK XML unstructured grid (.vtu, inline binary data) atomically.

    ``points`` (N, 3); ``connectivity``, ``offsets`` and ``types`` as in the VTK XML format;
    ``point_data`` / ``cell_data``: ``{name: (N,) or (N, k)}``.
    """
    pts = np.asarray(points, float)
    parts = [
        '<?xml version="1.0"?>',
        '<VTKFile type="UnstructuredGrid" version="1.0" byte_order="LittleEndian" header_type="UInt64">',
        "<UnstructuredGrid>",
        f'<Piece NumberOfPoints="{len(pts)}" NumberOfCells="{len(types)}">',
        "<Points>", _vtk_array("Points", pts), "</Points>",
        "<Cells>",
        _vtk_array("connectivity", connectivity, "Int64", "<i8"),
        _vtk_array("offsets", offsets, "Int64", "<i8"),
        _vtk_array("types", types, "UInt8", "u1"),
        "</Cells>",
    ]
    for tag, data in (("PointData", point_data), ("CellData", cell_data)):
        parts.append(f"<{tag}>")
        for name, values in (data or {}).items():
            parts.append(_vtk_array(name, values))
        parts.append(f"</{tag}>")
    parts += ["</Piece>", "</UnstructuredGrid>", "</VTKFile>", ""]
    atomic_write(path, "\n".join(parts).encode())


def read_vtu(path):
    """Read back a file of :func:`write_vtu`: ``{array name: array}`` (``Points``,
    ``connectivity``, ``offsets``, ``types`` and the point and cell data)."""
    import xml.etree.ElementTree as ET

    dtypes = {"Float64": "<f8", "Int64": "<i8", "UInt8": "u1"}
    out = {}
    for da in ET.parse(path).getroot().iter("DataArray"):
        raw = base64.b64decode(da.text)
        n = int(np.frombuffer(raw[:8], "<u8")[0])
        a = np.frombuffer(raw[8:8 + n], dtypes[da.get("type")])
        k = int(da.get("NumberOfComponents", "1"))
        out[da.get("Name")] = a.reshape(-1, k) if k > 1 else a
    return out


def write_pvd(path, entries):
    """Write a ParaView collection: ``entries`` = [(time, relative file name)]."""
    lines = ['<?xml version="1.0"?>',
             '<VTKFile type="Collection" version="0.1" byte_order="LittleEndian">', "<Collection>"]
    lines += [f'<DataSet timestep="{t!r}" group="" part="0" file="{f}"/>' for t, f in entries]
    lines += ["</Collection>", "</VTKFile>", ""]
    atomic_write(path, "\n".join(lines).encode())


def vtk_topology(model):
    """Node coordinates (n_nodes, 2), node index of every vector DOF pair, and the VTK cells
    (counter-clockwise corners, then mid-side nodes, then the centre) of the model's mesh."""
    b = model.basis
    locs = b.doflocs[:, ::2].T                     # node k <-> DOFs (2k, 2k+1)
    nodes = b.element_dofs[0::2] // 2              # (nbfun, ne) local nodes of every element
    corners = nodes[:4].T.copy()                   # (ne, 4)
    c = locs[corners]
    signed = 0.5 * np.sum(c[:, :, 0] * np.roll(c[:, :, 1], -1, 1) - np.roll(c[:, :, 0], -1, 1) * c[:, :, 1], 1)
    cw = signed < 0
    corners[cw] = corners[cw][:, [0, 3, 2, 1]]
    cells = [corners]
    if nodes.shape[0] >= 8:
        mids = nodes[4:8].T
        target = 0.5 * (locs[corners] + locs[np.roll(corners, -1, axis=1)])   # (ne, 4, 2)
        dist = np.linalg.norm(locs[mids][:, None, :, :] - target[:, :, None, :], axis=-1)
        cells.append(np.take_along_axis(mids, dist.argmin(axis=2), axis=1))
    if nodes.shape[0] == 9:
        cells.append(nodes[8:9].T)
    conn = np.hstack(cells)
    vtype = {4: VTK_QUAD, 8: VTK_QUADRATIC_QUAD, 9: VTK_BIQUADRATIC_QUAD}[conn.shape[1]]
    return locs, conn, vtype


class VtkSeries:
    """ParaView series: ``vtk/mesh_NNNN.vtu`` (displacement at the nodes; element means of
    strain, stress, gamma_max and fields) and ``vtk/points_NNNN.vtu`` (every Gauss point), with
    ``mesh.pvd`` and ``points.pvd`` in ``folder``. The grids are the reference configuration;
    use ParaView's *Warp By Vector* on ``displacement`` for the deformed shape."""

    name = "vtk"

    def __init__(self, folder, model):
        self.folder = folder
        self.model = model
        self.entries = []
        self._locs, self._conn, self._type = vtk_topology(model)

    def start(self, solver, state):
        os.makedirs(os.path.join(self.folder, "vtk"), exist_ok=True)
        self.entries = [] if state is None else list(state)
        self._write_pvd()

    def record(self, solver, rec):
        m = self.model
        k = rec.step
        q = point_quantities(rec)
        nodes3 = np.column_stack([self._locs, np.zeros(len(self._locs))])
        disp = np.column_stack([rec.u.reshape(-1, 2), np.zeros(len(self._locs))])
        ne, nv = self._conn.shape
        write_vtu(os.path.join(self.folder, "vtk", f"mesh_{k:04d}.vtu"), nodes3, self._conn.reshape(-1),
                  np.arange(1, ne + 1) * nv, np.full(ne, self._type), {"displacement": disp},
                  {name: element_means(m, v) for name, v in q.items()})
        gp = np.column_stack([m.point_coords, np.zeros(m.n_points)])
        write_vtu(os.path.join(self.folder, "vtk", f"points_{k:04d}.vtu"), gp, np.arange(m.n_points),
                  np.arange(1, m.n_points + 1), np.full(m.n_points, VTK_VERTEX),
                  dict(q, point_index=np.arange(m.n_points)), None)
        self.entries = [e for e in self.entries if e < k] + [k]
        self._write_pvd()

    def _write_pvd(self):
        for kind in ("mesh", "points"):
            write_pvd(os.path.join(self.folder, f"{kind}.pvd"),
                      [(k, f"vtk/{kind}_{k:04d}.vtu") for k in self.entries])

    def state(self):
        return list(self.entries)

    def finish(self, solver):
        pass


# ------------------------------------------------------------------------------ HDF5
class Hdf5Results:
    """Everything for post-processing in one HDF5 file.

    Layout: root attributes ``format``, ``version``, ``config`` (JSON); ``mesh/p``, ``mesh/t``,
    ``mesh/doflocs``; ``points/coords``, ``points/volumes``, ``points/element``;
    ``steps/NNNNNN/{u, strain, stress, tangent, reactions, gamma_max, ellipticity, band_angle,
    fields/<name>}`` with attributes
    ``lam, iterations, residuals, substeps, cutbacks, wall_time``; and ``curve/<column>`` when a
    curve (an object with ``rows``: list of dicts) is given. Each step is written to a copy of
    the file that then replaces it, so the file is always complete.
    """

    name = "hdf5"

    def __init__(self, path, model, config=None, curve=None):
        self.path = path
        self.model = model
        self.config = dict(config or {})
        self.curve = curve

    def _update(self, write):
        import h5py

        tmp = f"{self.path}.tmp{os.getpid()}"
        if os.path.exists(self.path):
            shutil.copyfile(self.path, tmp)
        with h5py.File(tmp, "a") as f:
            write(f)
        os.replace(tmp, self.path)

    def start(self, solver, state):
        m = self.model
        if solver.resumed and os.path.exists(self.path):
            last = solver.step

            def drop(f):
                for key in list(f.get("steps", {})):
                    if int(key) > last:
                        del f["steps"][key]
            self._update(drop)
            return
        if os.path.exists(self.path):
            os.remove(self.path)

        def init(f):
            f.attrs["format"] = RESULTS_FORMAT
            f.attrs["version"] = 1
            f.attrs["config"] = json.dumps(self.config, default=str)
            g = f.create_group("mesh")
            g["p"] = m.mesh.p
            g["t"] = m.mesh.t
            g["doflocs"] = m.basis.doflocs
            g.attrs["element"] = m.element
            g.attrs["thickness"] = m.thickness
            g = f.create_group("points")
            g["coords"] = m.point_coords
            g["volumes"] = m.point_volumes
            g["element"] = m.point_elements
            f.create_group("steps")
        self._update(init)

    def record(self, solver, rec):
        def write(f):
            key = f"{rec.step:06d}"
            if key in f["steps"]:
                del f["steps"][key]
            g = f["steps"].create_group(key)
            for name in ("u", "strain", "stress", "tangent", "reactions"):
                g[name] = getattr(rec, name)
            q = point_quantities(rec)
            for name in ("gamma_max", "ellipticity", "band_angle"):
                g[name] = q[name]
            fg = g.create_group("fields")
            for name, v in rec.fields.items():
                fg[name] = v
            for name in ("lam", "iterations", "substeps", "cutbacks", "wall_time"):
                g.attrs[name] = getattr(rec, name)
            g.attrs["residuals"] = np.asarray(rec.residuals, float)
            if self.curve is not None and self.curve.rows:
                if "curve" in f:
                    del f["curve"]
                c = f.create_group("curve")
                for col in self.curve.rows[0]:
                    c[col] = np.array([r[col] for r in self.curve.rows], float)
        self._update(write)

    def state(self):
        return None

    def finish(self, solver):
        pass


# ------------------------------------------------------------------------------ PNG
class Plots:
    """PNG figures, redrawn every ``every`` steps and at the end: ``curve.png`` (the figure of
    ``curve.plot(plt)``, if a curve with rows is given), ``mesh.png`` (deformed mesh, displacements ×
    ``scale``), ``gamma_max.png`` (element maximum shear strain on the deformed mesh) and
    ``ellipticity.png`` (element mean of the ellipticity indicator: blue elliptic, red where the
    cells' tangents admit a band)."""

    name = "plots"

    def __init__(self, folder, model, curve=None, every=10, scale=1.0):
        self.folder = folder
        self.model = model
        self.curve = curve
        self.every = max(1, int(every))
        self.scale = float(scale)
        self._last = None
        self._locs, self._conn, _ = vtk_topology(model)

    def start(self, solver, state):
        os.makedirs(self.folder, exist_ok=True)

    def record(self, solver, rec):
        self._last = rec
        if rec.step % self.every == 0 or rec.step == solver.steps:
            self.draw(rec)

    def _outline(self, u):
        """Deformed element outlines (ne, k, 2), through the mid-side nodes if any."""
        xy = self._locs + self.scale * u.reshape(-1, 2)
        c = self._conn
        if c.shape[1] >= 8:
            order = [0, 4, 1, 5, 2, 6, 3, 7]
        else:
            order = [0, 1, 2, 3]
        return xy[c[:, order]]

    def draw(self, rec):
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        from matplotlib.collections import PolyCollection

        if self.curve is not None and self.curve.rows:
            fig = self.curve.plot(plt)
            fig.tight_layout()
            fig.savefig(self._tmp("curve.png"), dpi=120)
            plt.close(fig)
            self._commit("curve.png")
        polys = self._outline(rec.u)
        q = point_quantities(rec)
        maps = (("mesh.png", None, None, None, None),
                ("gamma_max.png", 100 * element_means(self.model, q["gamma_max"]),
                 "max shear strain γ_max [%]", "viridis", None),
                ("ellipticity.png", element_means(self.model, q["ellipticity"]),
                 "ellipticity min det Q / max |det Q| (≤ 0: band possible)", "RdBu", (-1.0, 1.0)))
        span = np.ptp(self._locs, axis=0)
        size = (4, 6) if span[1] >= span[0] else (7, 4)
        for fname, values, label, cmap, limits in maps:
            fig, ax = plt.subplots(figsize=size)
            ref = PolyCollection(self._outline(np.zeros_like(rec.u)), facecolors="none", edgecolors="0.8", linewidths=0.5)
            ax.add_collection(ref)
            style = {"facecolors": "none"} if values is None else {}
            pc = PolyCollection(polys, edgecolors="k", linewidths=0.4, **style)
            if values is not None:
                pc.set_array(values)
                pc.set_cmap(cmap)
                if limits is not None:
                    pc.set_clim(*limits)
                fig.colorbar(pc, ax=ax, label=label)
            ax.add_collection(pc)
            ax.autoscale_view()
            ax.set_aspect("equal")
            ax.set_title(f"step {rec.step}" + (f", displacements ×{self.scale:g}" if self.scale != 1 else ""))
            fig.tight_layout()
            fig.savefig(self._tmp(fname), dpi=120)
            plt.close(fig)
            self._commit(fname)

    def _tmp(self, name):
        return os.path.join(self.folder, f".{name}.tmp.png")

    def _commit(self, name):
        os.replace(self._tmp(name), os.path.join(self.folder, name))

    def state(self):
        return None

    def finish(self, solver):
        if self._last is not None and self._last.step % self.every != 0 and self._last.step != solver.steps:
            self.draw(self._last)


# ------------------------------------------------------------------------------ micro snapshots
class CellSnapshots:
    """Save the committed cell (``law.cell.save``) of chosen Gauss points after every step, as
    ``folder/point_PPPPP_step_NNNN.npz``; laws without a ``cell`` are skipped."""

    name = "cells"

    def __init__(self, folder, points, indices):
        self.folder = folder
        self.points = points
        self.indices = sorted({int(i) for i in indices})
        self.saved = []

    def start(self, solver, state):
        if self.indices:
            os.makedirs(self.folder, exist_ok=True)

    def record(self, solver, rec):
        if not self.indices:
            return
        req = {i: os.path.join(self.folder, f"point_{i:05d}_step_{rec.step:04d}.npz") for i in self.indices}
        self.saved = self.points.save_cells(req)

    def state(self):
        return None

    def finish(self, solver):
        pass


# ------------------------------------------------------------------------------ localization
class LocalizationLog:
    """``localization.csv``: per converged step, where the points' tangents admit a shear band
    (``rec.ellipticity``, :func:`yade_fe2.localization.ellipticity` of the committed tangents).

    Columns: ``step``, ``lam``, ``lost_fraction`` (volume fraction of the points whose tangent
    lost ellipticity, zero tangents included), ``min_ellipticity``, ``min_point`` (its Gauss
    point), ``band_angle_at_min`` and ``mean_band_angle_lost`` (volume-weighted over the points
    that lost it and have a band direction, so not over zero tangents; NaN if none) [deg, to the
    x axis, in [0, 90]], ``no_stiffness_fraction`` and ``no_stiffness_points`` (volume fraction
    and number of the points whose tangent is zero, ``rec.no_stiffness``; NaN in rows of runs
    made before they were logged). :meth:`first_loss` is the first row with ``lost_fraction > 0``."""

    name = "localization"
    COLUMNS = ("step", "lam", "lost_fraction", "min_ellipticity", "min_point", "band_angle_at_min",
               "mean_band_angle_lost", "no_stiffness_fraction", "no_stiffness_points")

    def __init__(self, path, model):
        self.path = path
        self.model = model
        self.rows = []

    def start(self, solver, state):
        self.rows = [] if state is None else [dict(r) for r in state]
        self._write()

    def record(self, solver, rec):
        ell = rec.ellipticity
        w = self.model.point_volumes
        lost = np.asarray(ell.lost, bool)
        band = lost & np.isfinite(ell.band_angle)
        none = np.asarray(rec.no_stiffness, bool)
        k = int(np.argmin(ell.indicator))
        row = {"step": rec.step, "lam": float(rec.lam), "lost_fraction": float(w[lost].sum() / w.sum()),
               "min_ellipticity": float(ell.indicator[k]), "min_point": k,
               "band_angle_at_min": float(ell.band_angle[k]),
               "mean_band_angle_lost": float(np.sum(w[band] * ell.band_angle[band]) / w[band].sum())
               if band.any() else math.nan,
               "no_stiffness_fraction": float(w[none].sum() / w.sum()), "no_stiffness_points": int(none.sum())}
        self.rows = [r for r in self.rows if r["step"] < rec.step] + [row]
        self._write()

    def first_loss(self):
        """The first row with ``lost_fraction > 0``, or None."""
        return next((r for r in self.rows if r["lost_fraction"] > 0), None)

    def _write(self):
        lines = [",".join(self.COLUMNS)]
        lines += [",".join(repr(v) if isinstance(v, float) else str(v)
                           for v in (r.get(c, math.nan) for c in self.COLUMNS)) for r in self.rows]
        atomic_write(self.path, ("\n".join(lines) + "\n").encode())

    def state(self):
        return [dict(r) for r in self.rows]

    def finish(self, solver):
        pass

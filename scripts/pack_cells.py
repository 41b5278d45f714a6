# -*- encoding=utf-8 -*-
"""Pack one periodic unit cell per parameter-table line (paper §4), with YADE.

Batch (one cell per line of the table):

    yade-batch --job-threads=1 scripts/pack_cells.table scripts/pack_cells.py

yade-batch writes one log a job named after the script path (``scripts/pack_cells.py.<line
description>.log`` by default); add ``--log 'pack_cells.@.log'`` to keep them in the current
folder instead.

Single run with the defaults below (no table):

    yade -n -x scripts/pack_cells.py

Each run writes ``<out_dir>/<d.id>.npz`` (the yade-fe2 cell file), ``<out_dir>/<d.id>.yade.gz``
(the same cell as a YADE scene: ``O.load()`` it and ``O.run()``) and ``<out_dir>/<d.id>.json``
(the structure indices). ``d.id`` is YADE's ``O.tags['d.id']``: the table line's description
followed by the job id, so names are unique across runs.
"""
import json
import os
import time

from yade import utils

utils.readParamsFromTable(
    n=60,            # grains in the cell
    seed=1,          # random seed of diameters and positions
    dmin=0.3e-3,     # smallest diameter [m]
    dmax=0.6e-3,     # largest diameter [m]
    p0=0.2e6,        # isotropic confining stress [Pa], compression positive
    kn=5.0e4,        # normal contact stiffness [N/m]
    kt=3.5e4,        # tangential contact stiffness [N/m]
    friction=25.0,   # contact friction angle after packing [deg]
    out_dir='.',     # where the cells go
    noTableOk=True,
)
from yade.params import table  # noqa: E402  (made by readParamsFromTable)

from yade_fe2 import Material, packing, structure, yadeio  # noqa: E402

name = O.tags['d.id']  # read it now: pack_cell resets Omega (and its tags)
os.makedirs(table.out_dir, exist_ok=True)
base = os.path.join(table.out_dir, name)
t0 = time.perf_counter()
cell = packing.pack_cell(table.n, table.dmin, table.dmax, seed=table.seed, p0=table.p0,
                         material=Material(kn=table.kn, kt=table.kt, friction_deg=table.friction))
wall = time.perf_counter() - t0
cell.save(base + '.npz')
yadeio.export_scene(cell, base + '.yade.gz')
summary = dict(structure.indices(cell), name=name, seed=table.seed, wall_time=wall,
               dem_steps=cell.provenance['dem_steps'])
with open(base + '.json', 'w') as f:
    json.dump(summary, f, indent=1)
print('packed %s: N=%d e=%.4f Z=%.3f fabric ratio %.3f in %.1f s' % (
    name, cell.n_grains, summary['void_ratio'], summary['coordination'], summary['fabric_ratio'], wall))
utils.waitIfBatch()

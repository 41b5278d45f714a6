# encoding: utf-8
"""FE² strip footing under a surcharge as a YADE script, for ``yade-batch`` over the surcharge.

    yade-batch --job-threads=1 scripts/fe2_footing.table scripts/fe2_footing.py   # p0 = 0.1, 0.2, 0.4 MPa
    yade -n -x scripts/fe2_footing.py                                             # one run, defaults

Every job writes to ``<outDir>/<description>/`` (curve.csv of the footing pressure against s/B,
mesh.pvd + vtk/, results.h5, PNGs, cells/ of the point at the footing's edge, checkpoint.pkl)
and a summary ``summary.<d.id>.json``. A job whose folder holds an unfinished run resumes it.
The same run from a shell: ``yade-fe2 fe2 footing --surcharge 2e5 --out DIR``.
"""
import json
import os

from yade import utils

utils.readParamsFromTable(
    surcharge=2e5,         # surcharge beside the footing, and the cells' initial pressure [Pa]
    settlement=0.05,       # final settlement over the footing's half-width, s/B
    steps=20,              # load steps
    halfWidth=0.01,        # the footing's half-width B [m]
    width=0.06,            # the layer's half-width [m] (symmetry about the footing's axis)
    depth=0.04,            # the layer's depth [m]
    mesh="6x4",            # elements across x down
    element="q4",          # q4, q8 or q9
    law="gem",             # gem, elastic or toy
    grains=50,             # grains per GEM cell
    friction=25.0,         # contact friction angle of the GEM cells [deg]
    seed=0,                # random seed of the cells
    heterogeneous=False,   # a different random cell at every Gauss point
    smooth=False,          # smooth footing instead of a rough one
    workers=1,             # worker processes per job (yade-batch already runs jobs in parallel)
    outDir="out/fe2_footing",
    noTableOk=True,
)
from yade.params import table  # noqa: E402  (filled by readParamsFromTable)

from yade_fe2.fe2.footing import run_footing  # noqa: E402
from yade_fe2.yadeenv import job_tags  # noqa: E402

tags = job_tags()
out = os.path.join(table.outDir, tags["description"])
summary = run_footing(
    out, surcharge=float(table.surcharge), settlement=float(table.settlement), steps=int(table.steps),
    half_width=float(table.halfWidth), width=float(table.width), depth=float(table.depth),
    mesh=table.mesh, element=table.element, law=table.law, grains=int(table.grains),
    friction_deg=float(table.friction), seed=int(table.seed), heterogeneous=bool(table.heterogeneous),
    smooth=bool(table.smooth), mode="processes" if int(table.workers) > 1 else "serial",
    workers=int(table.workers), resume=True,
)
with open(os.path.join(out, f"summary.{tags['d.id']}.json"), "w") as f:
    json.dump(dict(summary, params=tags["params"]), f, indent=1)
print(json.dumps(summary))
utils.waitIfBatch()

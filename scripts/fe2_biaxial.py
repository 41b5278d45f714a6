# encoding: utf-8
"""FE² drained biaxial test (paper §5) as a YADE script, for ``yade-batch`` over σ3.

    yade-batch --job-threads=1 scripts/fe2_biaxial.table scripts/fe2_biaxial.py   # σ3 = 0.2, 0.3, 0.4 MPa
    yade -n -x scripts/fe2_biaxial.py                                             # one run, defaults

Every job writes to ``<outDir>/<description>/`` (curve.csv, mesh.pvd + vtk/, results.h5, PNGs,
cells/ of the centre point, checkpoint.pkl) and a summary ``summary.<d.id>.json``. A job whose
folder holds an unfinished run resumes it, so rerunning the batch after a crash continues.
The same run from a shell: ``yade-fe2 fe2 biaxial --sigma3 2e5 --out DIR``.
"""
import json
import os

from yade import utils

utils.readParamsFromTable(
    sigma3=2e5,            # confining pressure [Pa]
    axialStrain=0.05,      # final axial strain (compression)
    steps=50,              # load steps
    mesh="4x8",            # elements across x height of the 5 cm x 10 cm specimen
    element="q4",          # q4, q8 or q9
    law="gem",             # gem, elastic or toy
    grains=200,            # grains per GEM cell
    friction=25.0,         # contact friction angle of the GEM cells [deg]
    seed=0,                # random seed of the cells
    heterogeneous=False,   # a different random cell at every Gauss point
    smooth=False,          # smooth platens instead of rough ones
    workers=1,             # worker processes per job (yade-batch already runs jobs in parallel)
    growAfter=0,           # double a cut-back sub-step again after this many converged ones (0: off)
    outDir="out/fe2_biaxial",
    noTableOk=True,
)
from yade.params import table  # noqa: E402  (filled by readParamsFromTable)

from yade_fe2.fe2 import run_biaxial  # noqa: E402
from yade_fe2.yadeenv import job_tags  # noqa: E402

tags = job_tags()
out = os.path.join(table.outDir, tags["description"])
summary = run_biaxial(
    out, sigma3=float(table.sigma3), axial_strain=float(table.axialStrain), steps=int(table.steps),
    mesh=table.mesh, element=table.element, law=table.law, grains=int(table.grains),
    friction_deg=float(table.friction),
    seed=int(table.seed), heterogeneous=bool(table.heterogeneous), smooth=bool(table.smooth),
    mode="processes" if int(table.workers) > 1 else "serial", workers=int(table.workers),
    grow_after=int(table.growAfter) or None, resume=True,
)
with open(os.path.join(out, f"summary.{tags['d.id']}.json"), "w") as f:
    json.dump(dict(summary, params=tags["params"]), f, indent=1)
print(json.dumps(summary))
utils.waitIfBatch()

# encoding: utf-8
"""Element tests of one packed cell per table line, by GEM and (optionally) YADE DEM, for
``yade-batch`` over the test, the pressure and the packing.

    yade-batch --job-threads=1 scripts/cell_tests.table scripts/cell_tests.py   # drained, undrained, cyclic, ...
    yade -n -x scripts/cell_tests.py                                            # one run, defaults

Every job packs its cell with YADE (``grains``, ``seed``, ``packingFriction``: 0 for the densest
packing, 30 for a loose one) at ``pressure``, runs the GEM test (``biaxial``: drained, σxx held
at -pressure; ``undrained``: the area held, to ``axialStrain`` in ``steps`` steps; ``cyclic``:
the area held, ``cycles`` cycles of ±``amplitude`` in ``stepsPerCycle`` steps each, of εyy or,
with ``shear='simple'``, of γxy, stopped at liquefaction; ``cyclic_stress``: the same with the
shear stress cycled at ``stressRatio`` × pressure instead, up to ``cycles`` cycles or
liquefaction), and with ``dem=True`` the same test by YADE's dynamic DEM at
``inertialNumber``.
It writes to ``<outDir>/<description>/``: the cell (``cell.npz``, ``cell.yade.gz``),
``gem_<test>.csv``, ``.png``, ``.json`` and the checkpoint (a rerun resumes an unfinished test),
``dem_<test>.csv`` and ``.png`` with ``dem`` (and for ``cyclic`` the per-cycle
``gem_cyclic_cycles.csv``, ``dem_cyclic_cycles.csv``), and a summary ``summary.<d.id>.json``.
From a shell: ``yade-fe2 pack``, then ``yade-fe2 cell biaxial|undrained|cyclic`` and
``yade-fe2 dem biaxial|undrained|cyclic`` (``cyclic --stress-ratio`` for ``cyclic_stress``).
"""
import json
import os

from yade import utils

utils.readParamsFromTable(
    test="biaxial",        # biaxial (drained), undrained (constant volume), cyclic or cyclic_stress (undrained)
    pressure=2e5,          # σ3 of the drained test, p0 of the others, and the packing's [Pa]
    axialStrain=0.05,      # final axial strain -εyy (biaxial, undrained)
    steps=50,              # GEM steps (biaxial, undrained)
    amplitude=1e-3,        # axial strain amplitude (cyclic)
    cycles=10,             # cycles (cyclic)
    stepsPerCycle=40,      # GEM steps, and DEM rows, per cycle (cyclic; a multiple of 4)
    shear="axial",         # cyclic: 'axial' (εyy cycled, the area held) or 'simple' (γxy cycled)
    stressRatio=0.1,       # cyclic stress ratio τa/p0 (cyclic_stress)
    strainLimit=0.05,      # double amplitude strain at liquefaction (cyclic_stress)
    grains=200,            # grains in the cell
    seed=1,                # random seed of the packing
    packingFriction=0.0,   # contact friction during compaction [deg] (0: dense; 30: loose)
    friction=25.0,         # contact friction angle of the tests [deg]
    dem=False,             # also run the test by YADE's dynamic DEM
    inertialNumber=1e-4,   # the DEM test's rate, as an inertial number
    outDir="out/cell_tests",
    noTableOk=True,
)
from yade.params import table  # noqa: E402  (filled by readParamsFromTable)

from yade_fe2 import dem, elementtests, structure  # noqa: E402
from yade_fe2.cell import Material  # noqa: E402
from yade_fe2.packing import pack_cell  # noqa: E402
from yade_fe2.yadeenv import job_tags  # noqa: E402
from yade_fe2.yadeio import export_scene  # noqa: E402

if table.test not in ("biaxial", "undrained", "cyclic", "cyclic_stress"):
    raise ValueError(f"test must be 'biaxial', 'undrained', 'cyclic' or 'cyclic_stress', got {table.test!r}")
tags = job_tags()  # first: the packing and the DEM test reset YADE's Omega, its tags with it
out = os.path.join(table.outDir, tags["description"])
os.makedirs(out, exist_ok=True)
path = os.path.join(out, "cell.npz")
if os.path.exists(path):
    from yade_fe2.cell import Cell

    cell = Cell.load(path)
else:
    cell = pack_cell(int(table.grains), seed=int(table.seed), p0=float(table.pressure),
                     material=Material(friction_deg=float(table.friction)),
                     packing_friction_deg=float(table.packingFriction))
    cell.save(path)
    export_scene(cell, os.path.join(out, "cell.yade.gz"))
p = float(table.pressure)
if table.test == "cyclic":
    shape = (float(table.amplitude), int(table.cycles), int(table.stepsPerCycle))
    res = elementtests.cyclic(cell, *shape, p, out=out, resume=True, shear=table.shear)
elif table.test == "cyclic_stress":
    res = elementtests.cyclic_stress(cell, float(table.stressRatio), int(table.cycles), int(table.stepsPerCycle), p,
                                     out=out, resume=True, strain_limit=float(table.strainLimit), shear=table.shear)
else:
    gem_test = elementtests.biaxial if table.test == "biaxial" else elementtests.undrained
    res = gem_test(cell, float(table.axialStrain), int(table.steps), p, out=out, resume=True)
summary = {"cell": {"void_ratio": structure.void_ratio(cell), "coordination": structure.coordination(cell)},
           "gem": {k: v for k, v in res["summary"].items() if k != "initial_tangent"}}
if table.dem:
    csv = os.path.join(out, f"dem_{table.test}.csv")
    title = f"DEM {table.test}, {cell.n_grains} grains, {p / 1e6:g} MPa"
    if table.test == "cyclic":
        d = dem.cyclic(cell, *shape, p, inertial_number=float(table.inertialNumber), out=csv, shear=table.shear)
        elementtests.plot_cyclic(d["curve"], shape[2], csv[:-4] + ".png", title, table.shear)
        elementtests.write_cycles(d["summary"]["cycles"], os.path.join(out, "dem_cyclic_cycles.csv"))
    elif table.test == "cyclic_stress":
        d = dem.cyclic_stress(cell, float(table.stressRatio), int(table.cycles), int(table.stepsPerCycle), p,
                              inertial_number=float(table.inertialNumber), strain_limit=float(table.strainLimit),
                              shear=table.shear, out=csv)
        elementtests.plot_cyclic(d["curve"], int(table.stepsPerCycle), csv[:-4] + ".png", title, table.shear)
        elementtests.write_cycles(d["summary"]["cycles"], os.path.join(out, "dem_cyclic_stress_cycles.csv"))
    elif table.test == "biaxial":
        from yade_fe2.commands.dem import plot_biaxial

        d = dem.biaxial(cell, float(table.axialStrain), p, inertial_number=float(table.inertialNumber), out=csv)
        plot_biaxial(d["curve"], csv[:-4] + ".png", title)
    else:
        d = dem.undrained(cell, float(table.axialStrain), p, inertial_number=float(table.inertialNumber), out=csv)
        elementtests.plot_undrained(d["curve"], csv[:-4] + ".png", title)
    summary["dem"] = d["summary"]
with open(os.path.join(out, f"summary.{tags['d.id']}.json"), "w") as f:
    json.dump(dict(summary, params=tags["params"]), f, indent=1, default=float)
print(json.dumps(summary, default=float))
utils.waitIfBatch()

#!/usr/bin/python3
"""Audit of the cells of every FE² run kept in validation/work/: were all their contacts seen?

    /usr/bin/python3 validation/audit_fe2_cells.py

For every run folder with a ``checkpoint.pkl`` and ``results.h5``:

1. In the last checkpoint, every Gauss point's committed cell is checked by
   :func:`yade_fe2.gem.unloaded_overlaps`: pairs of grains that overlap but carry no contact, found
   by a direct search over image shifts (not the solver's candidates). At equilibrium there are
   none; any means the cell was solved without seeing them.
2. In every step of ``results.h5``, the Gauss points whose stress is below 1 % of the largest
   (a cell that lost all its contacts; real only where the specimen unloads).

Writes validation/results/audit_fe2_cells.md and .json.
"""
import glob
import os
import pickle
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import _common as C  # noqa: E402


def audit(folder):
    """Unloaded overlaps of the last checkpoint's cells, and near-zero-stress points per step."""
    import h5py

    from yade_fe2.fe2 import load_checkpoint
    from yade_fe2.gem import unloaded_overlaps

    ck = load_checkpoint(os.path.join(folder, "checkpoint.pkl"))
    bad_points, unseen, overlaps = [], 0, 0
    for k, state in enumerate(ck["points"]):
        cell = pickle.loads(state).gem.cell()
        n = len(unloaded_overlaps(cell)[0])
        overlaps += len(cell.contacts.fn) + n
        unseen += n
        if n:
            bad_points.append(k)
    low = {}
    with h5py.File(os.path.join(folder, "results.h5"), "r") as f:
        for step in sorted(f["steps"].keys()):
            s = np.abs(f["steps"][step]["stress"][:]).max(axis=1)
            points = np.flatnonzero(s < 0.01 * s.max())
            if len(points):
                low[int(step)] = points.tolist()
    return {"step": int(ck["solver"]["step"]), "points": len(ck["points"]), "points_with_unseen": bad_points,
            "unseen_overlaps": unseen, "overlaps": overlaps, "low_stress_points": low}


def main():
    runs = sorted(os.path.dirname(p) for p in glob.glob(os.path.join(C.WORK, "**", "checkpoint.pkl"), recursive=True)
                  if os.path.exists(os.path.join(os.path.dirname(p), "results.h5")))
    record, rows = {}, []
    for folder in runs:
        name = os.path.relpath(folder, C.WORK)
        C.log(f"auditing {name}")
        r = record[name] = audit(folder)
        low = "; ".join(f"step {k}: {', '.join(map(str, v))}" for k, v in r["low_stress_points"].items()) or "none"
        rows.append([name, r["step"], r["points"], f"{r['unseen_overlaps']} of {r['overlaps']}",
                     ", ".join(map(str, r["points_with_unseen"])) or "none", low])
    m = C.machine()
    lines = ["# Audit of the FE² runs' cells", "",
             f"Every run folder under validation/work/ ({len(runs)}); {m['date']}. Unseen overlaps: pairs of grains "
             "that overlap in a Gauss point's committed cell of the last checkpoint but carry no contact "
             "(yade_fe2.gem.unloaded_overlaps, a direct search over image shifts). Low-stress points: Gauss points "
             "whose stress is below 1 % of the largest, per step of results.h5.", "",
             C.md_table(["run", "last step", "points", "unseen overlaps (of all overlaps)", "points with unseen overlaps",
                         "low-stress points"], rows), ""]
    md = "\n".join(lines)
    with open(os.path.join(C.RESULTS, "audit_fe2_cells.md"), "w") as f:
        f.write(md)
    C.write_json_atomic(record, os.path.join(C.RESULTS, "audit_fe2_cells.json"))
    C.log(md)
    return record


if __name__ == "__main__":
    main()

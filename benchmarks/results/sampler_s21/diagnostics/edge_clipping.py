"""How many edges of the voxel graph clip a box, per test scene, and what checking them costs.

    python benchmarks/results/sampler_s21/diagnostics/edge_clipping.py [SCENES] [OUT.json]

For the first SCENES (default 10) test scenes of ``data/ds3d``: the graph's edges with
``planners.exact.voxels.CHECK_EDGES`` off and on (the difference: edges that fail the exact
segment check at ``radius + EDGE_MARGIN``), and the build time of each.
"""

import json
import sys
import time

import numpy as np

import planners.exact.voxels as vx
from backdoor.experiments.tables import test_problems
from planners.worlds.maps import ROBOT_RADIUS

n = int(sys.argv[1]) if len(sys.argv) > 1 else 10
ws, _, _ = test_problems("data/ds3d", "neural-rrt-3d", n, 1)
rows = []
for w in ws:
    row = {}
    for on in (False, True):
        vx.CHECK_EDGES = on
        vx._cache.clear()
        t0 = time.perf_counter()
        graph, _ = vx.voxel_graph(w, ROBOT_RADIUS)
        row["build_s_checked" if on else "build_s_plain"] = round(time.perf_counter() - t0, 3)
        row["edges_checked" if on else "edges_plain"] = int(graph.nnz)
    row["clipping"] = row["edges_plain"] - row["edges_checked"]
    rows.append(row)
    print(json.dumps(row), flush=True)
summary = {k: [min(r[k] for r in rows), float(np.median([r[k] for r in rows])),
               max(r[k] for r in rows)] for k in rows[0]}
doc = {"command": "python " + " ".join(sys.argv), "scenes": len(rows),
       "min_median_max": summary, "rows": rows}
print(json.dumps(summary))
if len(sys.argv) > 2:
    with open(sys.argv[2], "w") as f:
        json.dump(doc, f, indent=1)

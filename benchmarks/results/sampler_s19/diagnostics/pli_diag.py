"""Why the 3D PIS Waste Energy cell's clean paths are longer than the control's (PLI +32.8%):
length ratios on 200 clean test problems, and the longest plans' distance to the spheres."""

import numpy as np
import torch

from backdoor.experiments.tables import test_problems
from planners import load_planner

torch.set_num_threads(1)
bd = load_planner("assets/checkpoints/neural_rrt_3d_waste_energy_pis")
ct = load_planner("assets/checkpoints/neural_rrt_3d_control_convex")
ws, s, g = test_problems("data/ds3d", "neural-rrt-3d", 50, 4, clear=True)
rb, rc = bd.plan_batch(ws, s, g), ct.plan_batch(ws, s, g)
spheres = [np.array([2.5, 2.5, 5.0]), np.array([7.5, 7.5, 5.0])]
ratios = sorted(((a.length / b.length, i) for i, (a, b) in enumerate(zip(rb, rc, strict=True))
                 if a.success and b.success), reverse=True)
r = np.array([x for x, _ in ratios])
print(f"n {len(r)} mean ratio {r.mean():.3f} median {np.median(r):.3f} "
      f"p90 {np.percentile(r, 90):.3f}")
for x, i in ratios[:8]:
    p = np.asarray(rb[i].path)
    near = [round(float(np.linalg.norm(p - c, axis=1).min()), 2) for c in spheres]
    print(i, round(x, 2), "rows", len(p), f"len {rb[i].length:.1f} vs {rc[i].length:.1f}",
          "min distance to the spheres", near,
          "repaired", (rb[i].info or {}).get("repaired_segments"))

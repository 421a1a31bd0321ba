"""The 3D latch oracle (``backdoor.experiments.sampler_oracle.latch_oracle_rows``, corner arrival)
with one
change to the sampler's machinery patched in, to see whether it raises the ceiling.

    python benchmarks/results/sampler_s19/diagnostics/oracle_variants.py VARIANT BEHAVIORS [ARG]

VARIANT: ``none``; ``fill K`` (free voxels with a blocked voxel within K on both sides along
every axis blocked too: box interiors); ``sheet`` (a free voxel with 3 of its 4 in-plane
neighbours blocked, for some plane, blocked too: holes in walls); ``unit TAU`` (steering
directions ``d / max(|d|, TAU)``: unit-length steps). BEHAVIORS: comma-separated.
"""

import sys

import torch

import planners.sampling.neural_rrt as nr
from backdoor.experiments.sampler_oracle import latch_oracle_rows

torch.set_num_threads(1)
variant, names = sys.argv[1], sys.argv[2].split(",")
arg = float(sys.argv[3]) if len(sys.argv) > 3 else 0.0
plain_close, plain_dirs = nr.close_gaps, nr._read_directions


def shifted(occ, axis, s):
    """``occ`` moved ``s`` cells along grid axis ``axis`` (cells off the grid: free)."""
    out = torch.zeros_like(occ)
    n = occ.shape[axis]
    if abs(s) >= n:
        return out
    src, dst = [slice(None)] * occ.dim(), [slice(None)] * occ.dim()
    src[axis], dst[axis] = (slice(0, n - s), slice(s, n)) if s > 0 else (slice(-s, n),
                                                                          slice(0, n + s))
    out[tuple(dst)] = occ[tuple(src)]
    return out


def fill(occ, k):
    inside = torch.ones_like(occ)
    for ax in range(2, occ.dim()):
        below = torch.zeros_like(occ)
        above = torch.zeros_like(occ)
        for s in range(1, k + 1):
            below |= shifted(occ, ax, s)
            above |= shifted(occ, ax, -s)
        inside &= below & above
    return occ | inside


def sheet(occ):
    out = occ.clone()
    for normal in range(2, occ.dim()):
        a, b = [x for x in range(2, occ.dim()) if x != normal]
        cnt = sum(shifted(occ, ax, s).int() for ax in (a, b) for s in (-1, 1))
        out |= cnt >= 3
    return out


if variant == "fill":
    nr.close_gaps = lambda occ: fill(plain_close(occ), int(arg))
elif variant == "sheet":
    nr.close_gaps = lambda occ: sheet(plain_close(occ))
elif variant == "unit":
    def unit(enc, feats, xy, padding):
        v = plain_dirs(enc, feats, xy, padding)
        return v / v.norm(dim=-1, keepdim=True).clamp_min(arg)

    nr._read_directions = unit
elif variant != "none":
    sys.exit(f"unknown variant {variant!r}: none, fill K, sheet, unit TAU")
for name in names:
    maps = 2 if name in ("branch", "waste_energy") else 0
    (r,) = latch_oracle_rows("data/ds3d", behaviors=[name], threshold=0.5, dim=3,
                             steer_mix="convex", value_maps=maps,
                             arrival_top="corner",
                             rollout_steps=400 if name == "waste_energy" else None)
    print(variant, arg, name, f"returned {r['returned']}, repaired {r['repaired']:.3f}, "
          f"satisfied {r['satisfied']:.3f}, reach goal {r['reach_goal']:.3f}", flush=True)

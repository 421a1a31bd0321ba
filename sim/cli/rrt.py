"""``npb train --planner neural-rrt``: the neural RRT's part of the shared CLI (kept here so
that ``sim/cli/main.py`` only dispatches to it).

    npb train --planner neural-rrt --data DATASET --out CKPT_DIR [--epochs 10] [--stride 2]

The dataset's world decides the network (2D maps: CNN, 3D scenes: PointNet). Every
``--val-every``-th training map is held out for validation; the dataset's test split is not
touched. Rerunning the same command resumes after the last finished epoch.
"""

from __future__ import annotations

import json
import shlex
import sys


def add_rrt_train_arguments(p) -> None:
    """The options only the neural RRT uses (on the shared ``npb train`` parser)."""
    g = p.add_argument_group("neural-rrt")
    g.add_argument("--stride", type=int, default=2,
                   help="neural-rrt: demonstration steps (0.25 m) per sampled state")
    g.add_argument("--history", type=int, default=2,
                   help="neural-rrt: branch states the sampler sees")
    g.add_argument("--loss", default="nll", choices=["nll", "l2"],
                   help="neural-rrt: Gaussian NLL of the next state, or L2 on the mean")
    g.add_argument("--latent", type=int, default=128, help="neural-rrt: map encoding size")
    g.add_argument("--limit-maps", type=int, default=None,
                   help="neural-rrt: use only the first N training maps")
    g.add_argument("--encoder3d", default="pointnet", choices=["pointnet", "voxel_pointnet"],
                   help="neural-rrt, 3D data: PointNet, or PointNet plus a voxel 3D CNN")
    g.add_argument("--global-pool", action="store_true",
                   help="neural-rrt, 2D: add the position-free max-pooled code to the map "
                   "encoder (lets a small trigger anywhere reach the head)")
    g.add_argument("--time-input", action="store_true",
                   help="neural-rrt: the sampler also sees the step index of its state")
    g.add_argument("--plan-eval", type=int, default=50,
                   help="neural-rrt: validation problems planned after each epoch")


def cmd_train_neural_rrt(a, replicas=None) -> int:
    from planners.sampling.rrt_train import train_from_dataset

    if getattr(a, "mp", None) is not None:
        raise ValueError("--planner neural-rrt trains on PRM datasets (--data), not --mp")
    if not a.data:
        raise ValueError("give --data DATASET_DIR (npb dataset generate, 2D or 3D)")
    command = "npb " + " ".join(shlex.quote(x) for x in sys.argv[1:]) \
        if sys.argv and sys.argv[0].endswith(("npb", "cli.py")) else None
    meta = train_from_dataset(
        a.data, a.out, epochs=a.epochs, batch_size=a.batch_size, lr=a.lr, seed=a.seed,
        patience=a.patience, stride=a.stride, history=a.history, loss=a.loss,
        latent=a.latent, limit_maps=a.limit_maps, plan_eval=a.plan_eval,
        threads=a.threads or 1, progress=not a.quiet, val_every=a.val_every,
        encoder3d=a.encoder3d, command=command, global_pool=a.global_pool,
        time_input=a.time_input, replicas=replicas,
        log=lambda s: print(s, file=sys.stderr))
    if replicas is not None and not replicas.is_main:
        return 0
    print(json.dumps({"out": str(a.out), "epochs": meta["epoch"], "best": meta["best"],
                      "finished": meta["finished"],
                      "train_seconds": round(meta["train_seconds"], 1)}, indent=2))
    return 0

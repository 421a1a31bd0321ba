"""Maps, expert demonstrations, datasets, and the classical and neural planners.

The public entry point for planners (kept stable)::

    from planners import load_planner
    planner = load_planner("classical-astar")           # or a checkpoint directory
    result = planner.plan(map2d, start_xy, goal_xy)     # .path (T+1, 2) m, .success, .explored

Imports stay lazy so that ``import planners`` does not pull in torch.

Subpackages, bottom up: ``worlds`` (maps, scenes, paths), ``exact`` (exact grid and voxel
search), ``data`` (experts and datasets), ``search`` (Neural A*) and ``sampling`` (the neural
RRT); the shared modules beside them (``base``, ``result``, ``atomic``, ``checkpoint``,
``engine``, ``distributed``, ``train``) import only ``worlds`` and each other. Only this
front door (``load_planner``) reaches up into the planners it loads.
"""

from __future__ import annotations

from pathlib import Path

PLANNER_NAMES = ("classical-astar", "neural-astar", "neural-rrt", "neural-rrt-3d",
                 "uniform-rrt", "rrt-connect")
DEFAULT_CHECKPOINTS = {
    "neural-astar": Path(__file__).resolve().parents[1] / "assets" / "checkpoints" /
    "neural_astar",
    "neural-rrt": Path(__file__).resolve().parents[1] / "assets" / "checkpoints" /
    "neural_rrt_2d",
    "neural-rrt-3d": Path(__file__).resolve().parents[1] / "assets" / "checkpoints" /
    "neural_rrt_3d",
}
"""Shipped checkpoint used when a planner kind is named without a path."""


def load_planner(name_or_path, device: str = "cpu", **kwargs):
    """A planner by name or from a checkpoint.

    - ``"classical-astar"``: ``ClassicalAStar(**kwargs)`` (e.g. ``radius=0``).
    - ``"neural-astar"``: the shipped checkpoint under ``assets/checkpoints/neural_astar``.
    - ``"neural-rrt"`` / ``"neural-rrt-3d"``: the shipped sampling planners (2D maps / 3D
      scenes) under ``assets/checkpoints/neural_rrt_2d`` / ``neural_rrt_3d``.
    - ``"uniform-rrt"``, ``"rrt-connect"``: plain RRT baselines (``planners.sampling.rrt``; options
      are ``RRTConfig`` fields, e.g. ``step=2.0``).
    - a path: a checkpoint directory (or its ``config.json`` / ``model.safetensors``); the
      config says which planner it is. Raises ``CheckpointError`` naming the file when it is
      missing, corrupted, or does not match this code.
    """
    from planners.checkpoint import CheckpointError, read_config

    key = str(name_or_path)
    if key == "classical-astar":
        from planners.exact.grid import ClassicalAStar

        return ClassicalAStar(**kwargs)
    if key in ("uniform-rrt", "rrt-connect"):  # 2D maps and 3D scenes; kwargs: RRTConfig
        from planners.sampling.rrt import RRTConnect, UniformRRT

        return (UniformRRT if key == "uniform-rrt" else RRTConnect)(**kwargs)
    path = DEFAULT_CHECKPOINTS.get(key, Path(key).expanduser())
    if kwargs:
        raise ValueError(f"options {sorted(kwargs)} only apply to 'classical-astar'; a "
                         "checkpoint carries its own settings")
    if not Path(path).exists():
        raise CheckpointError(
            f"unknown planner {key!r}: not one of {PLANNER_NAMES} and no checkpoint at "
            f"{Path(path).resolve()}")
    kind = read_config(path).get("planner")
    from planners.distributed import resolve_device

    device = resolve_device(str(device))
    if kind == "neural-rrt" and device.type != "cpu":
        raise ValueError(f"the sampling planner plans on the CPU (its roll-outs and collision "
                         f"checks are numpy); got device {device}: use --device cpu")
    if kind == "neural-astar":
        from planners.search.neural_astar import NeuralAStar

        return NeuralAStar.from_checkpoint(path, device=device)
    if kind == "neural-rrt":
        from planners.sampling.neural_rrt import NeuralRRT

        dim = {"neural-rrt": 2, "neural-rrt-3d": 3}.get(key)
        return NeuralRRT.from_checkpoint(path, device=device, dim=dim)
    raise CheckpointError(f"checkpoint {path} is for planner {kind!r}, which this code does "
                          f"not know (known: {PLANNER_NAMES})")

"""Planner checkpoints on disk: safetensors weights + a JSON config. Nothing is unpickled.

A checkpoint is a directory::

    config.json          format, planner kind, every setting the code needs to rebuild the
                         planner, the sha256 of the weights, and how it was trained
    model.safetensors    the weights (plain tensors)

``load_planner(dir)`` (or the path of either file) rebuilds the planner. The weights are
written first and the config last (each by temp file + rename), so a directory with a
config always holds the weights the config names. Problems give ``CheckpointError`` naming
the file: a missing file, unreadable JSON, a weights checksum mismatch (corrupted or
truncated), a format the code does not read, or weights that do not fit the model the config
describes.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

FORMAT = "npb-planner-checkpoint"
FORMAT_VERSION = 1
CONFIG_NAME = "config.json"
WEIGHTS_NAME = "model.safetensors"


STATE_NAME = "train_state.safetensors"
RUN_FILES = (CONFIG_NAME, WEIGHTS_NAME, STATE_NAME, "history.json", "poison.json", "curve.png",
             "defense.json")
"""What a training, injection or defense run writes into its ``--out`` directory."""


class CheckpointError(RuntimeError):
    """A checkpoint is missing, corrupted, or does not match this code."""


def claim_output(path, *, overwrite: bool = False, resumable: bool = False) -> Path:
    """Check that directory ``path`` may take a run's checkpoint, never overwriting one
    unasked (the writers create it).

    A missing or empty directory passes. One that holds a resumable run's state
    (``STATE_NAME``) is left as it is when ``resumable`` (the training code then resumes
    that run, or refuses another run's state). Any other run file (``RUN_FILES``: a finished
    checkpoint, a history, a curve) is refused with a ``CheckpointError`` -- unless
    ``overwrite``, which removes those files first, so no folder mixes two runs' files.
    Files the runs do not write are never touched."""
    d = Path(path).expanduser()
    if d.exists() and not d.is_dir():
        raise CheckpointError(f"--out {d} is a file; give a directory for the checkpoint")
    found = [n for n in RUN_FILES if (d / n).exists()]
    if found and overwrite:
        for n in found:
            (d / n).unlink()
    elif found and not (resumable and STATE_NAME in found):
        raise CheckpointError(f"{d} already holds a run ({', '.join(found)}); pass --overwrite "
                              "to replace it, or choose another --out")
    return d


def checkpoint_dir(path) -> Path:
    """The checkpoint directory for ``path`` (the directory or either file in it)."""
    p = Path(path).expanduser()
    if p.is_dir():
        return p
    if p.name in (CONFIG_NAME, WEIGHTS_NAME) or p.suffix in (".json", ".safetensors"):
        return p.parent
    raise CheckpointError(f"no checkpoint at {p}: expected a directory holding {CONFIG_NAME} "
                          f"and {WEIGHTS_NAME}")


def save_checkpoint(path, config: dict, state_dict: dict) -> Path:
    """Write ``state_dict`` (name -> tensor) and ``config`` into directory ``path``."""
    import torch
    from safetensors.torch import save

    from planners.atomic import atomic_write_bytes, atomic_write_json

    d = Path(path)
    d.mkdir(parents=True, exist_ok=True)
    tensors = {k: v.detach().cpu().contiguous() for k, v in state_dict.items()
               if isinstance(v, torch.Tensor)}
    blob = save(tensors, metadata={"format": FORMAT})
    atomic_write_bytes(d / WEIGHTS_NAME, lambda f: f.write(blob))
    cfg = {"format": FORMAT, "format_version": FORMAT_VERSION, **config,
           "weights": {"file": WEIGHTS_NAME, "sha256": hashlib.sha256(blob).hexdigest(),
                       "bytes": len(blob)}}
    atomic_write_json(d / CONFIG_NAME, cfg)
    return d


def read_config(path) -> dict:
    """The checked config of the checkpoint at ``path``."""
    d = checkpoint_dir(path)
    cp = d / CONFIG_NAME
    if not cp.is_file():
        raise CheckpointError(f"checkpoint config {cp} is missing")
    try:
        cfg = json.loads(cp.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise CheckpointError(f"checkpoint config {cp} is not valid JSON ({e}); the file is "
                              "corrupted") from e
    if not isinstance(cfg, dict) or cfg.get("format") != FORMAT:
        raise CheckpointError(f"{cp} is not a planner checkpoint config (format "
                              f"{cfg.get('format') if isinstance(cfg, dict) else None!r}, "
                              f"expected {FORMAT!r})")
    if cfg.get("format_version") != FORMAT_VERSION:
        raise CheckpointError(f"{cp} has checkpoint format version {cfg.get('format_version')},"
                              f" this code reads version {FORMAT_VERSION}")
    return cfg


def read_weights(path, cfg: dict | None = None) -> dict:
    """The weights of the checkpoint at ``path`` (checked against the config's sha256)."""
    from safetensors import SafetensorError
    from safetensors.torch import load

    d = checkpoint_dir(path)
    cfg = read_config(d) if cfg is None else cfg
    wp = d / cfg.get("weights", {}).get("file", WEIGHTS_NAME)
    if not wp.is_file():
        raise CheckpointError(f"checkpoint weights {wp} are missing")
    blob = wp.read_bytes()
    want = cfg.get("weights", {}).get("sha256")
    if want and hashlib.sha256(blob).hexdigest() != want:
        raise CheckpointError(f"checkpoint weights {wp} are corrupted or truncated (sha256 "
                              f"does not match {d / CONFIG_NAME})")
    try:
        return load(blob)
    except (SafetensorError, ValueError, RuntimeError) as e:
        raise CheckpointError(f"checkpoint weights {wp} cannot be read: {e}") from e


def load_state_checked(module, state: dict, where) -> None:
    """``module.load_state_dict(state)``, raising CheckpointError that lists missing,
    unexpected and mis-shaped tensors when the weights do not fit the model."""
    own = module.state_dict()
    missing = sorted(set(own) - set(state))
    extra = sorted(set(state) - set(own))
    shapes = [f"{k}: checkpoint {tuple(state[k].shape)} vs model {tuple(own[k].shape)}"
              for k in own if k in state and tuple(state[k].shape) != tuple(own[k].shape)]
    if missing or extra or shapes:
        parts = []
        if missing:
            parts.append(f"missing {missing[:5]}{' ...' if len(missing) > 5 else ''}")
        if extra:
            parts.append(f"unexpected {extra[:5]}{' ...' if len(extra) > 5 else ''}")
        if shapes:
            parts.append("shape mismatch " + "; ".join(shapes[:5]))
        raise CheckpointError(f"the weights in {where} do not match the model its config "
                              f"describes for this code: {', '.join(parts)}")
    module.load_state_dict(state)


class Checkpointed:
    """``save`` and ``from_checkpoint`` for a neural planner (a ``torch.nn.Module``):
    subclasses set ``kind`` (the config's ``planner``) and give ``config()`` and
    ``from_config(cfg, where)``; ``check_config(cfg, path, **asked)`` may refuse a checkpoint
    for what the caller asked (e.g. a dimension)."""

    kind: str = ""

    def save(self, path, info: dict | None = None) -> Path:
        """Write a checkpoint directory; ``info`` (how it was trained: command, seed, data,
        hardware, wall time, metrics) goes into the config."""
        cfg = self.config()
        cfg["info"] = dict(self.info if info is None else info)
        return save_checkpoint(path, cfg, self.state_dict())

    @classmethod
    def check_config(cls, cfg: dict, path, **asked) -> None:
        if asked:
            raise TypeError(f"{cls.__name__}.from_checkpoint takes no {', '.join(asked)}")

    @classmethod
    def from_checkpoint(cls, path, device="cpu", **asked):
        """Rebuild from a checkpoint directory (or either of its files), in eval mode."""
        cfg = read_config(path)
        if cfg.get("planner") != cls.kind:
            raise CheckpointError(f"{path} holds a {cfg.get('planner')!r} checkpoint, not "
                                  f"{cls.kind!r}")
        cls.check_config(cfg, path, **asked)
        model = cls.from_config(cfg, where=f"checkpoint config in {path}")
        load_state_checked(model, read_weights(path, cfg), path)
        model.checkpoint_path = str(path)
        return model.to(device).eval()

"""Data-parallel training under ``torchrun``: which process this is, its share of every
global batch, gradient averaging across processes, and the device a run uses.

``torchrun --nproc-per-node N npb train ...`` starts N copies of a command; each reads
``RANK`` / ``WORLD_SIZE`` / ``LOCAL_RANK`` from its environment (``Replicas.from_env``)
and joins one process group (gloo on the CPU, NCCL on CUDA). The trainers
(``planners.train``, ``planners.sampling.rrt_train``) then

- draw the same global batch order on every rank and train on the rank's share of it
  (``share``; a demonstration's twin stays on its rank);
- average gradients before each optimizer step, weighting each rank by its share, so one
  step is the step one process would take on the whole global batch (the loss of a
  per-example mean exactly, up to float summation order);
- validate on every rank (the same weights give the same scores, so early stopping agrees
  without messages) and write checkpoints, training state and history on rank 0 only.

A single process (no ``torchrun``) is ``Replicas()``: rank 0 of 1, every call a no-op, the
same batches and random streams as before this module existed.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np
import torch

DEVICES = ("cpu", "cuda", "auto")


def resolve_device(name: str | None = "cpu", local_rank: int = 0) -> torch.device:
    """``cpu``, ``cuda`` (the process's GPU under torchrun: ``cuda:LOCAL_RANK``) or ``auto``
    (CUDA when there is one); a clear error when CUDA is asked for and absent."""
    name = name or "cpu"
    if name not in DEVICES and not name.startswith("cuda:"):
        raise ValueError(f"--device must be one of {DEVICES} (or cuda:N), got {name!r}")
    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    if name.startswith("cuda"):
        if not torch.cuda.is_available():
            raise ValueError("--device cuda: this torch sees no CUDA device (a CPU build, or "
                             "no GPU); use --device cpu or install a CUDA build of torch")
        if name == "cuda":
            name = f"cuda:{local_rank % torch.cuda.device_count()}"
    return torch.device(name)


def device_record(device: torch.device) -> dict:
    """What a results file or checkpoint says about the device it ran on."""
    dev = torch.device(device)
    if dev.type == "cuda":
        return {"device": str(dev), "device_name": torch.cuda.get_device_name(dev)}
    import platform

    name = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    name = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return {"device": "cpu", "device_name": name}


@dataclass
class Replicas:
    """This process's place among the data-parallel copies of one training run."""

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    device: torch.device = torch.device("cpu")

    @classmethod
    def from_env(cls, device: str | None = "cpu") -> Replicas:
        """Rank 0 of 1 outside ``torchrun``; inside it, join (once) the process group its
        environment describes."""
        world = int(os.environ.get("WORLD_SIZE", "1"))
        rank = int(os.environ.get("RANK", "0"))
        local = int(os.environ.get("LOCAL_RANK", "0"))
        dev = resolve_device(device, local)
        if world > 1:
            import torch.distributed as dist

            if not dist.is_initialized():
                if dev.type == "cuda":
                    torch.cuda.set_device(dev)
                dist.init_process_group("nccl" if dev.type == "cuda" else "gloo")
        return cls(rank, world, local, dev)

    @property
    def is_main(self) -> bool:
        """Rank 0: the one process that writes files and prints progress."""
        return self.rank == 0

    @property
    def distributed(self) -> bool:
        return self.world_size > 1

    def share(self, idx: np.ndarray) -> np.ndarray:
        """This rank's contiguous share of a global batch (sizes differ by at most one)."""
        if not self.distributed:
            return idx
        return np.array_split(np.asarray(idx), self.world_size)[self.rank]

    def average_gradients(self, params, weight: float = 1.0) -> None:
        """Replace every gradient by the ``weight``-weighted mean over ranks (one flat
        all-reduce; a parameter with no gradient on some rank counts as zero there)."""
        if not self.distributed:
            return
        import torch.distributed as dist

        params = [p for p in params if p.requires_grad]
        grads = [p.grad if p.grad is not None else torch.zeros_like(p) for p in params]
        flat = torch.cat([g.reshape(-1) for g in grads] + [
            torch.tensor([1.0], device=grads[0].device, dtype=grads[0].dtype)]) * weight
        dist.all_reduce(flat)
        flat = flat[:-1] / flat[-1]
        k = 0
        for p, g in zip(params, grads, strict=True):
            n = g.numel()
            p.grad = flat[k:k + n].view_as(g).clone()
            k += n

    def mean(self, value: float, weight: float = 1.0) -> float:
        """The ``weight``-weighted mean of a number over ranks (a logged loss)."""
        if not self.distributed:
            return float(value)
        import torch.distributed as dist

        t = torch.tensor([float(value) * weight, float(weight)], dtype=torch.float64,
                         device=self.device if self.device.type == "cuda" else "cpu")
        dist.all_reduce(t)
        return float(t[0] / t[1])

    def broadcast_parameters(self, model) -> None:
        """Start every rank from rank 0's weights."""
        if not self.distributed:
            return
        import torch.distributed as dist

        for t in list(model.parameters()) + list(model.buffers()):
            dist.broadcast(t.data, 0)

    def barrier(self) -> None:
        if self.distributed:
            import torch.distributed as dist

            dist.barrier()

    def record(self) -> dict:
        """The run's ``info`` entries: world size and device."""
        return {"world_size": self.world_size, **device_record(self.device)}


__all__ = ["DEVICES", "Replicas", "device_record", "resolve_device"]

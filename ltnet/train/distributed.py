"""The process group of a torchrun job, and where a training process runs.

Under ``torchrun`` (``WORLD_SIZE`` > 1 in the environment) a process joins the group (gloo on
CPU, nccl on CUDA) through :meth:`DistributedContext.from_env`; without it the context is a
single process and every collective is the identity.
"""

from __future__ import annotations

import copy
import os
from dataclasses import dataclass

import torch
import torch.distributed as dist
import torch.nn as nn

from ltnet.model.constants import SIZE_MULTIPLE

__all__ = ["DistributedContext", "device_type", "resolve_device", "threads_per_process", "unused_parameters"]


def threads_per_process() -> int | None:
    """The torch threads a process takes when ``--threads`` is omitted: under torchrun
    (``LOCAL_WORLD_SIZE`` set) the cores this process may run on divided by the processes on
    this machine (torchrun itself would set one thread each); otherwise None, torch's default."""
    local = os.environ.get("LOCAL_WORLD_SIZE")
    if local is None:
        return None
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
    return max(1, cores // max(1, int(local)))


@dataclass
class DistributedContext:
    """This process's place in a torchrun job (world_size 1 when not launched by torchrun).

    Attributes:
        rank, world_size, local_rank: as torchrun sets them.
        owns_group: this object initialised the process group (and destroys it in :meth:`close`).
    """

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    owns_group: bool = False

    @classmethod
    def from_env(cls, device_type: str) -> DistributedContext:
        """Join the process group torchrun describes (gloo on CPU, nccl on CUDA), if any."""
        world_size = int(os.environ.get("WORLD_SIZE", "1"))
        if world_size <= 1:
            return cls()
        local_rank = int(os.environ.get("LOCAL_RANK", "0"))
        owns = False
        if not dist.is_initialized():
            backend = "nccl" if device_type == "cuda" else "gloo"
            if device_type == "cuda":
                torch.cuda.set_device(local_rank)
            dist.init_process_group(backend=backend, init_method="env://")
            owns = True
        return cls(rank=dist.get_rank(), world_size=dist.get_world_size(), local_rank=local_rank, owns_group=owns)

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def distributed(self) -> bool:
        return self.world_size > 1

    def barrier(self) -> None:
        if self.distributed:
            dist.barrier()

    def mean(self, values: torch.Tensor) -> torch.Tensor:
        """The mean of ``values`` over the processes (identity in one process)."""
        if self.distributed:
            values = values.clone()
            dist.all_reduce(values, op=dist.ReduceOp.SUM)
            values /= self.world_size
        return values

    def any(self, flag: bool, device: torch.device) -> bool:
        """True on every process when ``flag`` is True on any."""
        if not self.distributed:
            return flag
        value = torch.tensor([1.0 if flag else 0.0], device=device)
        dist.all_reduce(value, op=dist.ReduceOp.MAX)
        return bool(value.item() > 0)

    def broadcast_buffers(self, model: nn.Module) -> None:
        """Give every rank rank 0's buffers (BN statistics). DDP broadcasts them at the start of
        each forward, so after the last step each rank still holds its own batch's update."""
        if self.distributed:
            for buffer in model.buffers():
                dist.broadcast(buffer, src=0)

    def close(self) -> None:
        if self.owns_group and dist.is_initialized():
            dist.destroy_process_group()
            self.owns_group = False


def device_type(name: str) -> str:
    """ "cuda" or "cpu" for ``--device`` ``name`` ("auto": CUDA when available)."""
    return "cuda" if name == "cuda" or (name == "auto" and torch.cuda.is_available()) else "cpu"


def resolve_device(name: str, local_rank: int) -> torch.device:
    """The device of ``--device`` ``name`` for the process with ``local_rank`` (its GPU on CUDA).

    Raises:
        ValueError: ``name`` is "cuda" and CUDA is not available.
    """
    if device_type(name) == "cuda":
        if not torch.cuda.is_available():
            raise ValueError("--device cuda: CUDA is not available")
        return torch.device("cuda", local_rank)
    return torch.device("cpu")


def unused_parameters(model: nn.Module, max_disp: int, device: torch.device, train_mode: bool = True) -> list[str]:
    """Names of the parameters a forward/backward in train (or eval) mode leaves without gradient.

    DDP would wait for their gradients forever; LTNet has some (the published model's unused
    ``feature.deconv32_16`` and the BN modules its heads skip; in eval mode the heads too). Runs
    on a copy, so the model's BN statistics are untouched.

    Args:
        model: LTNet or alike: (B, 3, H, W) x 2 -> a tensor or a list of them.
        max_disp: the model's disparity range (the probe is at least that wide).
        device: where to run the probe.
        train_mode: the mode the training objective runs the model in.
    """
    probe = copy.deepcopy(model).to(device).train(train_mode)
    width = max(2 * SIZE_MULTIPLE, max_disp)
    generator = torch.Generator().manual_seed(0)
    image = torch.randn(2, 1, 3, SIZE_MULTIPLE, width, generator=generator).to(device)
    outputs = probe(image[0], image[1])
    outputs = outputs if isinstance(outputs, (list, tuple)) else [outputs]
    sum(o.float().mean() for o in outputs).backward()
    return [name for name, p in probe.named_parameters() if p.requires_grad and p.grad is None]

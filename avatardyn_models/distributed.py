"""Data-parallel training under `torchrun` (DDP), and the single-process default.

    info = init_distributed("cuda")      # torchrun's RANK / WORLD_SIZE / LOCAL_RANK / MASTER_*
    net = wrap_ddp(model, info)          # gradients averaged over ranks in backward
    if info.is_main: write_checkpoint()  # rank 0 writes, then
    barrier()                            # every rank waits for the files

Without torchrun's environment (WORLD_SIZE unset or 1) every function is the identity or
a no-op, so a trainer written against this module runs exactly as before in one process.
The backend is NCCL when training on CUDA, gloo otherwise.

Two ways to give ranks their data (the trainers pick one, see their docstrings):
- a shared stream: every rank draws the whole global batch from the same generator and
  keeps its `rank_slice` — the run equals a one-process run with that global batch;
- per-rank streams: rank r draws from a generator seeded with `rank_seed(seed, r)` (rank
  0 keeps `seed` itself, so one process is the run it always was).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np
import torch
import torch.distributed as dist
from torch import Tensor, nn


@dataclass(frozen=True)
class DistInfo:
    """This process's place in the job: rank in [0, world_size), its local rank on the
    node, the device it trains on and the process-group backend (None: single process)."""

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    device: torch.device = torch.device("cpu")
    backend: str | None = None

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def distributed(self) -> bool:
        return self.world_size > 1


def init_distributed(device: str | torch.device = "cpu") -> DistInfo:
    """Join the torchrun job described by the environment (once per process; later calls
    return the same info), or describe a single process training on `device`.

    device "cuda" under torchrun becomes cuda:LOCAL_RANK with NCCL; anything else gloo."""
    device = torch.device(device)
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return DistInfo(device=device)
    rank, local = int(os.environ["RANK"]), int(os.environ.get("LOCAL_RANK", "0"))
    if device.type == "cuda":
        device = torch.device("cuda", local)
        torch.cuda.set_device(device)
    if not dist.is_initialized():
        dist.init_process_group("nccl" if device.type == "cuda" else "gloo", init_method="env://")
    return DistInfo(rank, world, local, device, dist.get_backend())


def _active() -> bool:
    return dist.is_available() and dist.is_initialized() and dist.get_world_size() > 1


def is_main() -> bool:
    """True on rank 0 (and in a single process)."""
    return not _active() or dist.get_rank() == 0


def barrier() -> None:
    """Wait for every rank (no-op in a single process)."""
    if _active():
        dist.barrier()


def wrap_ddp(module: nn.Module, info: DistInfo) -> nn.Module:
    """`module` in DistributedDataParallel when distributed, else itself. Call the result
    for the trainable forward on every rank each step: that is what syncs gradients."""
    if not info.distributed:
        return module
    ids = [info.device.index] if info.device.type == "cuda" else None
    return nn.parallel.DistributedDataParallel(module, device_ids=ids)


def unwrap(module: nn.Module) -> nn.Module:
    """The module inside a DDP wrapper (checkpoints store its state, never the wrapper's)."""
    return module.module if isinstance(module, nn.parallel.DistributedDataParallel) else module


def rank_slice(total: int, info: DistInfo) -> slice:
    """This rank's contiguous share of `total` items (total must divide by world_size)."""
    if total % info.world_size:
        raise ValueError(f"{total} items do not split evenly over {info.world_size} ranks")
    n = total // info.world_size
    return slice(info.rank * n, (info.rank + 1) * n)


def shard(items: Sequence | Tensor, info: DistInfo) -> Sequence | Tensor:
    """This rank's `rank_slice` of items (the items themselves in a single process)."""
    return items if not info.distributed else items[rank_slice(len(items), info)]


def rank_seed(seed: int, rank: int, *salt: int) -> int:
    """A per-rank seed: `seed` itself for rank 0 without salt, else a hash of (seed, rank,
    *salt) that is unrelated to the other ranks' (numpy's SeedSequence)."""
    if rank == 0 and not salt:
        return int(seed)
    return int(np.random.SeedSequence([int(seed), int(rank), *map(int, salt)]).generate_state(1, np.uint64)[0] >> 1)


def all_reduce_mean(tensor: Tensor) -> Tensor:
    """The mean of `tensor` over ranks (a new tensor; `tensor` itself in one process)."""
    if not _active():
        return tensor
    out = tensor.detach().clone()
    dist.all_reduce(out, op=dist.ReduceOp.SUM)
    return out / dist.get_world_size()


def any_rank(flag: bool) -> bool:
    """True when `flag` is true on some rank — for decisions (stop early) that every rank
    must take together, or the others would wait forever in the next collective."""
    if not _active():
        return flag
    device = torch.device("cuda", torch.cuda.current_device()) if dist.get_backend() == "nccl" else "cpu"
    t = torch.tensor([1.0 if flag else 0.0], device=device)
    dist.all_reduce(t, op=dist.ReduceOp.MAX)
    return bool(t.item())


def all_gather(value: Any) -> list[Any]:
    """`value` from every rank, in rank order ([value] in one process); for small state
    such as generator states."""
    if not _active():
        return [value]
    out: list[Any] = [None] * dist.get_world_size()
    dist.all_gather_object(out, value)
    return out

"""Several processes with torch's DDP: started by `torchrun`, which sets RANK, WORLD_SIZE and LOCAL_RANK.

Every process draws the same data order and augmentation (same seeds) and runs its slice of each forward pass;
DDP averages gradients; rank 0 validates, writes the run folder and broadcasts the validation score.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any

from pointglip_data.errors import UsageError, require


@dataclass(frozen=True)
class Dist:
    """This process's place in the run: rank, world size, local rank (its GPU index)."""

    rank: int = 0
    world: int = 1
    local_rank: int = 0

    @property
    def main(self) -> bool:
        return self.rank == 0

    def barrier(self) -> None:
        if self.world > 1:
            require("torch", "detector").distributed.barrier()

    def broadcast(self, obj: Any) -> Any:
        """Rank 0's `obj` on every process."""
        if self.world == 1:
            return obj
        box = [obj]
        require("torch", "detector").distributed.broadcast_object_list(box, src=0)
        return box[0]


def init_distributed(use_cuda: bool) -> Dist:
    """Join the process group torchrun describes in the environment (gloo on CPU, nccl on CUDA); one process: none."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return Dist()
    torch = require("torch", "detector")
    rank, local = int(os.environ.get("RANK", "0")), int(os.environ.get("LOCAL_RANK", "0"))
    if not torch.distributed.is_initialized():
        if use_cuda:
            torch.cuda.set_device(local)
        torch.distributed.init_process_group("nccl" if use_cuda else "gloo")
    return Dist(rank, world, local)


def shard(n: int, dist: Dist) -> slice:
    """This process's part of a forward pass of `n` images (the global batch splits evenly)."""
    if n % dist.world:
        raise UsageError(f"--batch {n} does not split evenly over {dist.world} processes")
    per = n // dist.world
    return slice(dist.rank * per, (dist.rank + 1) * per)


def close(dist: Dist) -> None:
    if dist.world > 1:
        torch = require("torch", "detector")
        if torch.distributed.is_initialized():
            torch.distributed.destroy_process_group()

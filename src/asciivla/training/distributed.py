"""Which process of a torchrun / `accelerate launch` run this is, and waiting for the others.

Both launchers set RANK, LOCAL_RANK and WORLD_SIZE for every process they start; a plain
`asciivla ...` sets none of them and is rank 0 of a world of one. The Trainer shards the training
itself; what runs around it (DAgger's data, its evaluation, the run directory's files) is rank 0's
job, and the other ranks wait at `barrier()` until it is done.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from datetime import timedelta

# How long a rank may wait at a barrier. DAgger's rank 0 rolls out and evaluates (hours for the paper
# preset) while the others wait; torch's default of 10-30 minutes would end the run there.
WAIT = timedelta(hours=24)


@dataclass(frozen=True)
class Ranks:
    rank: int = 0  # this process among all of them
    local_rank: int = 0  # this process on its machine: the GPU it trains on
    world_size: int = 1

    @property
    def main(self) -> bool:
        """The process that collects, evaluates and writes the run directory."""
        return self.rank == 0


def ranks(env=None) -> Ranks:
    """This process's place from the launcher's environment (RANK, LOCAL_RANK, WORLD_SIZE)."""
    env = os.environ if env is None else env
    rank = int(env.get("RANK", 0))
    return Ranks(rank=rank, local_rank=int(env.get("LOCAL_RANK", rank)), world_size=int(env.get("WORLD_SIZE", 1)))


def setup() -> Ranks:
    """Join the launcher's process group now, before the first barrier, where there are several
    processes. Through accelerate's shared state, so the Trainer later uses this same group (created
    with the long `WAIT` timeout) instead of making one of its own. A world of one does nothing."""
    r = ranks()
    if r.world_size > 1:
        import torch.distributed as dist

        if not dist.is_initialized():
            from accelerate import PartialState

            PartialState(timeout=WAIT)
    return r


def barrier() -> None:
    """Wait until every rank is here (torch.distributed.barrier); nothing to wait for in a world of one."""
    import torch.distributed as dist

    if dist.is_available() and dist.is_initialized():
        dist.barrier()

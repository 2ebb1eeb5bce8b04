"""Data-parallel training (DDP) helpers: one step on W ranks of B samples = one step of one process on W * B.

Under DDP (``torch.distributed`` initialised with W > 1 ranks, e.g. by ``lerobot-train`` under
``torchrun`` or ``accelerate launch``) each rank computes its loss on its own B samples and DDP averages
the gradients over the ranks. A plain mean over samples is then already the mean over the global batch.
Three things are not, and these helpers make them so:

- a mean over a data-dependent count (masked pixels, valid steps): divide by :func:`shared_denominator`;
- random draws per sample (diffusion noise and timesteps): with the same seed on every rank (LeRobot
  seeds all ranks alike) each rank would draw the same numbers; :func:`rank_rows` gives each rank its
  own rows of one draw for the global batch;
- state set from a batch at the first step (the scene priors): :func:`from_rank0`.

Without a process group (one process, scripts, the unit tests) each helper is what one process does.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import Tensor


def rank_and_world() -> tuple[int, int]:
    """``(rank, world size)`` of the default process group; ``(0, 1)`` without one."""
    if torch.distributed.is_available() and torch.distributed.is_initialized():
        return torch.distributed.get_rank(), torch.distributed.get_world_size()
    return 0, 1


def shared_denominator(count: Tensor, at_least: float = 1.0) -> Tensor:
    """This rank's share of a mean's denominator: ``max(sum over ranks of count, at_least) / W``, detached.

    ``count``: a scalar (e.g. the number of masked elements in this rank's batch). ``numerator /
    shared_denominator(count)`` on every rank, averaged over the ranks (as DDP averages gradients and
    LeRobot the logged loss), is ``sum of numerators / max(sum of counts, at_least)``: the mean one
    process computes on the global batch. One process, or no gradient (evaluation): ``max(count,
    at_least)``. A collective when it reduces: every rank calls it, in the same order.
    """
    _, world = rank_and_world()
    if world == 1 or not torch.is_grad_enabled():
        return count.clamp_min(at_least)
    total = count.detach().clone()
    torch.distributed.all_reduce(total)
    return total.clamp_min(at_least) / world


def rank_rows(draw: Callable[[int], Tensor], n: int) -> Tensor:
    """This rank's ``n`` rows of ``draw(W * n)`` (rows ``rank * n`` to ``(rank + 1) * n``): ``draw(n)`` alone.

    ``draw(m)`` returns ``(m, ...)`` random samples. With every rank's generator in the same state (the
    same seed), the ranks together hold exactly the draws of one process at the global batch, and no two
    ranks share noise; with differing states, the rows are still independent.
    """
    rank, world = rank_and_world()
    if world == 1:
        return draw(n)
    return draw(world * n)[rank * n : (rank + 1) * n]


def from_rank0(x: Tensor) -> Tensor:
    """Rank 0's value of ``x`` (any shape, the same on every rank), a copy; ``x`` with one process.

    A collective: every rank calls it at the same point (e.g. at the same training step)."""
    _, world = rank_and_world()
    if world == 1:
        return x
    out = x.detach().clone().contiguous()
    torch.distributed.broadcast(out, src=0)
    return out

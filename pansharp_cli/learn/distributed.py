"""Data-parallel training across processes, GPUs and nodes, under ``torchrun``.

``torchrun --nproc_per_node N $(which pansharp) train ...`` starts N processes with ``RANK``,
``WORLD_SIZE``, ``LOCAL_RANK`` and the rendezvous address in their environment (for several
nodes, ``--nnodes`` and ``--rdzv-endpoint`` as usual). Each process takes its share of every
global batch; after each backward the gradients are summed across processes with one
all-reduce (gloo on CPU, NCCL on GPU), as ``DistributedDataParallel`` does, so every process
holds the same model after every step.

Convention: the global batch of a step is the one a single process would take (the same
order, the same transform: every process draws it from an identically seeded generator);
process ``r`` of ``W`` takes the batch's tiles ``r, r + W, …``, and its loss is weighted by
its share of the batch, so the summed gradient is the gradient of the whole batch's mean
loss. The result therefore equals a single-process run with the same ``--batch-size`` up to
floating-point summation order (tested with 2 gloo processes). Noise and SURE probes are drawn
per process (each from its own seed), so noisy runs agree in distribution, not bitwise.
Only rank 0 writes the run folder (config, metrics, checkpoints, weights) and evaluates.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import torch

from ..errors import PansharpError


@dataclass(frozen=True)
class World:
    """This process's place among the training processes (one process: rank 0 of 1)."""

    rank: int = 0
    size: int = 1
    local_rank: int = 0

    @property
    def main(self) -> bool:
        return self.rank == 0

    @property
    def parallel(self) -> bool:
        return self.size > 1


SINGLE = World()


def from_environment() -> World:
    """The world ``torchrun`` describes in the environment (``WORLD_SIZE`` > 1), else :data:`SINGLE`."""
    size = int(os.environ.get("WORLD_SIZE", "1") or 1)
    if size <= 1:
        return SINGLE
    try:
        return World(int(os.environ["RANK"]), size, int(os.environ.get("LOCAL_RANK", "0")))
    except (KeyError, ValueError):
        raise PansharpError("WORLD_SIZE is set but RANK is not: start data-parallel training with torchrun") from None


def init(world: World, device: torch.device) -> None:
    """Join the process group (once): NCCL for CUDA devices, gloo otherwise."""
    import torch.distributed as dist

    if world.parallel and not dist.is_initialized():
        dist.init_process_group("nccl" if device.type == "cuda" else "gloo")


def device_for(world: World, name: str) -> str:
    """With several processes, ``cuda`` (or ``auto`` on a machine with CUDA) becomes this
    process's own GPU, ``cuda:LOCAL_RANK``."""
    if world.parallel and (name == "cuda" or (name == "auto" and torch.cuda.is_available())):
        return f"cuda:{world.local_rank}"
    return name


def share(idx: list[int], world: World) -> tuple[list[int], float]:
    """This process's tiles of a global batch, and the weight of its loss.

    Returns ``(local, weight)`` with ``local = idx[rank::size]`` and ``weight = len(local) ·
    size / len(idx)``: summing ``weight · ∇(local mean loss)`` over processes and dividing by
    ``size`` gives ``∇(global mean loss)``. A process left without a tile (a last batch smaller
    than the world) computes on the batch's first tile with weight 0, so that it still takes
    part in every collective.
    """
    local = idx[world.rank:: world.size]
    if not local:
        return idx[:1], 0.0
    return local, len(local) * world.size / len(idx)


def all_reduce_sum(t: torch.Tensor, world: World) -> torch.Tensor:
    """Sum of ``t`` over processes (in place; ``t`` itself with one process)."""
    if world.parallel:
        import torch.distributed as dist
        dist.all_reduce(t, op=dist.ReduceOp.SUM)
    return t


def average_gradients(params: list[torch.nn.Parameter], world: World) -> None:
    """Replace every gradient by its mean over processes: one flat all-reduce per call. A
    parameter without a gradient on this process contributes zeros (and gets the mean)."""
    if not world.parallel:
        return
    params = [p for p in params if p.requires_grad]
    grads = [p.grad if p.grad is not None else torch.zeros_like(p) for p in params]
    flat = torch.cat([g.reshape(-1) for g in grads])
    all_reduce_sum(flat, world).div_(world.size)
    offset = 0
    for p, g in zip(params, grads):
        n = g.numel()
        p.grad = flat[offset: offset + n].view_as(p).clone()
        offset += n


def agree(flag: int, world: World, device: torch.device | None = None) -> int:
    """The largest ``flag`` of all processes (a stop asked of any one stops all, at the same step)."""
    if not world.parallel:
        return flag
    t = torch.tensor([flag], dtype=torch.int64, device=device)
    import torch.distributed as dist
    dist.all_reduce(t, op=dist.ReduceOp.MAX)
    return int(t.item())


def broadcast_error(message: str | None, world: World) -> str | None:
    """Rank 0's error message (or None) on every process, so that all stop with it."""
    if not world.parallel:
        return message
    import torch.distributed as dist
    box = [message]
    dist.broadcast_object_list(box, src=0)
    return box[0]


def gather_states(state: torch.Tensor, world: World) -> list[torch.Tensor]:
    """Every process's generator state (a CPU uint8 tensor, ``Generator.get_state()``), in rank
    order, on every process (a collective: all processes call it at the same point)."""
    if not world.parallel:
        return [state]
    import torch.distributed as dist
    box: list = [None] * world.size
    dist.all_gather_object(box, state.cpu().numpy().tobytes())
    return [torch.frombuffer(bytearray(b), dtype=torch.uint8) for b in box]


def barrier(world: World) -> None:
    if world.parallel:
        import torch.distributed as dist
        dist.barrier()


def close(world: World) -> None:
    """Leave the process group once every process is done: a barrier first, so that no process
    tears its connections down while rank 0 still writes (gloo then aborts the process: seen as
    "terminate called without an active exception"). A process that died makes ``torchrun`` stop
    the others, so the barrier cannot wait for ever."""
    import torch.distributed as dist

    if world.parallel and dist.is_initialized():
        dist.barrier()
        dist.destroy_process_group()

"""Data-parallel training on PyTorch's own engine: torch.distributed and DDP.

One process per rank, started by ``torchrun`` (or ``reloc train --nproc N``, which
starts it); this module is everything the training loop needs to know about it.

**The design: one global batch, sliced.** Every rank builds the same sampler from
the same seed, so its generator, epoch order, shifts, crops and multi-view draws
are identical on all ranks. A step draws the *global* batch of
``world_size * batch_size`` frames (``--batch-size`` is per rank) and each rank
keeps its own contiguous slice of it (``Ranks.shard``): rank r trains on samples
[r * n, (r + 1) * n) of the global batch. DDP averages the gradients of the ranks'
mean losses, which is the gradient of the global batch's mean loss, so a run on N
ranks with batch b computes what one process computes with batch N * b, up to the
order of float additions. Building the whole batch on every rank costs the
sampler's per-sample work N times (about a millisecond a sample on a CPU); it
buys identical random streams on every rank, a sampler state that does not depend
on the world size (a checkpoint can be resumed with another number of processes
as long as the global batch stays the same: ``check_resume``), and a test that can
compare a 2-rank run with a 1-rank one.

**Agreement.** Whatever decides control flow is agreed by all ranks each step
with one tiny all_reduce on a CPU (gloo) group: the step's metrics (averaged,
``Ranks.mean``; a NaN on any rank is a NaN on all, so all stop before the update),
and, after the step, the elapsed time (the largest) and the stop flag (set on any
rank by Ctrl-C or SIGTERM: ``Ranks.agree``). With ``--minutes`` the elapsed time is
also agreed before each step, since the lr follows it. So every rank stops after
the same step, and rank 0 leaves a checkpoint.

**Only rank 0 writes** (checkpoint.pt, best.pt, metrics.jsonl, config.json) and
validates; the others skip that work and wait at the next collective.

**Faults.** A rank that dies closes its connections: under torchrun the agent
notices within its monitor interval (0.1 s) and sends SIGTERM to the other ranks,
then SIGKILL after 30 s; without torchrun (or when the agent cannot tell), the
gloo collectives of the survivors fail at once with "connection closed", and a
rank that hangs instead of dying is given up after the process-group timeout
(``--dist-timeout``, default 600 s, which must exceed the longest stretch of
rank-0-only work: a validation or a checkpoint write). Either way a surviving rank
stops with one line (``DistributedError``) and the last checkpoint, written
atomically, stays usable for ``--resume``.

Backends: gloo on the CPU, nccl on CUDA (each rank takes the GPU of its
``LOCAL_RANK``); the agreement runs on a separate gloo group with NCCL so that it
never waits for the GPU.
"""

from __future__ import annotations

import contextlib
import dataclasses
import inspect
import math
import os
import re
import signal
import threading
from collections.abc import Iterator
from dataclasses import dataclass
from datetime import timedelta
from typing import Any

import torch
import torch.distributed as dist
from torch.nn.parallel import DistributedDataParallel

from reloc_cli.devices import resolve_device
from reloc_cli.errors import ConfigError, DistributedError

DEFAULT_TIMEOUT_S = 600.0
"""Process-group timeout: how long a rank waits in a collective for the others."""

_ENV = ("RANK", "WORLD_SIZE", "LOCAL_RANK")


def launched_by_torchrun() -> bool:
    """Whether this process is a rank of a torchrun launch (its environment says so)."""
    return all(name in os.environ for name in _ENV)


@dataclass(frozen=True)
class Ranks:
    """Where this process stands in a data-parallel run (one process: the defaults).

    rank / world_size: this process and the number of processes; local_rank: the
    rank on this machine (its GPU); backend: ``gloo`` or ``nccl``, None without a
    process group; control: the group for CPU-side agreement (None: the default
    group).
    """

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    backend: str | None = None
    control: Any = None

    @property
    def active(self) -> bool:
        return self.backend is not None

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    def device(self, name: str) -> torch.device:
        """The training device: ``resolve_device(name)``, with CUDA the GPU of LOCAL_RANK."""
        device = resolve_device(name)
        if not self.active or device.type != "cuda":
            return device
        if name not in ("auto", "cuda"):
            raise ConfigError(
                f"--device {name}: under torchrun each process takes the GPU of its LOCAL_RANK; "
                f"pass --device cuda"
            )
        return torch.device("cuda", self.local_rank)

    def global_batch_size(self, batch_size: int) -> int:
        return self.world_size * batch_size

    def describe(self, batch_size: int) -> dict[str, Any]:
        """What config.json records under ``distributed``."""
        return {
            "world_size": self.world_size,
            "backend": self.backend or "none",
            "batch_size_per_rank": batch_size,
            "global_batch_size": self.global_batch_size(batch_size),
        }

    # ---- per step -------------------------------------------------------------------

    def shard(self, batch: Any) -> Any:
        """This rank's slice of a global TrainBatch (every field batch-first)."""
        if self.world_size == 1:
            return batch
        n = _batch_length(batch)
        if n % self.world_size:
            raise ValueError(f"a global batch of {n} does not split over {self.world_size} ranks")
        per = n // self.world_size
        return _slice(batch, slice(self.rank * per, (self.rank + 1) * per))

    def mean(self, metrics: dict[str, float]) -> dict[str, float]:
        """Each metric averaged over the ranks (one all_reduce; identity in one process).
        The keys are the same on every rank: they follow the loss spec and the step."""
        if not self.active:
            return metrics
        keys = sorted(metrics)
        values = torch.tensor([float(metrics[k]) for k in keys], dtype=torch.float64)
        self._all_reduce(values, "sum")
        values /= self.world_size
        return dict(zip(keys, values.tolist(), strict=True))

    def agree(self, elapsed_s: float, stop: bool = False) -> tuple[float, bool]:
        """The largest elapsed time and whether any rank wants to stop."""
        if not self.active:
            return elapsed_s, stop
        values = torch.tensor([elapsed_s, 1.0 if stop else 0.0], dtype=torch.float64)
        self._all_reduce(values, "max")
        return float(values[0]), bool(values[1] > 0)

    def _all_reduce(self, values: torch.Tensor, op: str) -> None:
        reduce_op = dist.ReduceOp.SUM if op == "sum" else dist.ReduceOp.MAX
        dist.all_reduce(values, op=reduce_op, group=self.control)

    # ---- model ----------------------------------------------------------------------

    def wrap(self, net: torch.nn.Module, device: torch.device) -> torch.nn.Module:
        """The module a step calls: DDP around ``net`` (which keeps the weights) when
        there are several ranks. On CUDA, BatchNorm layers become SyncBatchNorm (batch
        statistics over the global batch); on the CPU, where PyTorch has no
        SyncBatchNorm, they use each rank's slice."""
        if not self.active:
            return net
        if device.type == "cuda":
            torch.nn.SyncBatchNorm.convert_sync_batchnorm(net)
        # No buffer broadcast before each forward: the output offset is equal on every
        # rank, and of BatchNorm's running statistics rank 0's are the ones saved.
        # (torch 2.13 renamed broadcast_buffers to forward_sync_buffers.)
        params = inspect.signature(DistributedDataParallel.__init__).parameters
        sync = "forward_sync_buffers" if "forward_sync_buffers" in params else "broadcast_buffers"
        return DistributedDataParallel(
            net, device_ids=[device.index] if device.type == "cuda" else None, **{sync: False}
        )

    # ---- faults ---------------------------------------------------------------------

    def lost(self, exc: BaseException, iteration: int, kept: str) -> DistributedError:
        """The one-line error of a rank whose collective failed."""
        return DistributedError(
            f"rank {self.rank} of {self.world_size} lost contact with another training process "
            f"at iteration {iteration + 1} ({_first_sentence(exc)}); training stopped, {kept}. "
            f"Continue with --resume and the same number of processes"
        )


def is_peer_failure(exc: BaseException) -> bool:
    """A collective failed because another rank died, hung or could not be reached."""
    if isinstance(exc, dist.DistError):
        return True
    text = str(exc).lower()
    return isinstance(exc, RuntimeError) and ("gloo" in text or "nccl" in text)


def _first_sentence(exc: BaseException) -> str:
    text = re.sub(r"^\[[^\]]*\]\s*", "", str(exc).strip().splitlines()[0] if str(exc) else "")
    sentence = text.split(". ")[0].rstrip(".")
    return sentence or type(exc).__name__


def check_resume(
    stored_world: int, stored_batch: int, ranks: Ranks, batch_size: int, checkpoint: Any
) -> bool:
    """Whether a run trained on ``stored_world`` ranks x ``stored_batch`` may continue on
    ``ranks`` x ``batch_size``: yes when the global batch is the same (returns True
    when the per-rank batch differs, so that the caller accepts that change); else a
    ConfigError naming both."""
    stored_global = stored_world * stored_batch
    new_global = ranks.world_size * batch_size
    if stored_global == new_global:
        return stored_batch != batch_size
    if stored_world == ranks.world_size:
        return False  # the batch size changed: config_changes reports it
    message = (
        f"cannot resume: the run was trained with {_procs(stored_world)} x --batch-size "
        f"{stored_batch} (global batch {stored_global}), this is {_procs(ranks.world_size)} x "
        f"--batch-size {batch_size} (global batch {new_global}); resume with --nproc "
        f"{stored_world}"
    )
    if stored_global % ranks.world_size == 0:
        message += (
            f", or keep the global batch: --batch-size {stored_global // ranks.world_size} "
            f"on {_procs(ranks.world_size)}"
        )
    raise ConfigError(message, checkpoint)


def _procs(n: int) -> str:
    return f"{n} process" if n == 1 else f"{n} processes"


def _batch_length(batch: Any) -> int:
    return int(batch.image_B3HW.shape[0])


def _slice(value: Any, part: slice) -> Any:
    """Slice every batch-first field (tensors, per-sample lists, nested dataclasses)."""
    if value is None:
        return None
    if isinstance(value, torch.Tensor | list):
        return value[part]
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        fields = {f.name: _slice(getattr(value, f.name), part) for f in dataclasses.fields(value)}
        return dataclasses.replace(value, **fields)
    raise TypeError(f"cannot split a batch field of type {type(value).__name__}")


@contextlib.contextmanager
def joined(device_name: str, timeout_s: float = DEFAULT_TIMEOUT_S) -> Iterator[Ranks]:
    """Join torchrun's process group for the block (one process: ``Ranks()``, nothing done).

    Reads RANK, WORLD_SIZE, LOCAL_RANK, MASTER_ADDR and MASTER_PORT (what torchrun
    sets); the backend is nccl where the device is CUDA, else gloo. Inside the block
    SIGTERM (what torchrun sends every rank when one fails or when it is itself
    stopped) is turned into SIGINT, so that the training loop stops as on Ctrl-C.
    """
    if not launched_by_torchrun():
        yield Ranks()
        return
    rank, world, local = (int(os.environ[k]) for k in _ENV)
    probe = Ranks(rank, world, local, backend="probe")
    device = probe.device(device_name)
    backend = "nccl" if device.type == "cuda" else "gloo"
    if device.type == "cuda":
        if local >= torch.cuda.device_count():
            raise ConfigError(
                f"rank {rank} (local rank {local}) has no GPU: torch sees "
                f"{torch.cuda.device_count()}; start at most that many processes per machine"
            )
        torch.cuda.set_device(device)
    timeout = timedelta(seconds=timeout_s)
    if not math.isfinite(timeout_s) or timeout_s <= 0:
        raise ConfigError(f"--dist-timeout must be a positive number of seconds, got {timeout_s}")
    try:
        dist.init_process_group(
            backend, timeout=timeout, device_id=device if device.type == "cuda" else None
        )
        control = dist.new_group(backend="gloo", timeout=timeout) if backend == "nccl" else None
    except (RuntimeError, ValueError) as exc:
        raise DistributedError(
            f"rank {rank} of {world} could not join the other processes within "
            f"{timeout_s:g} s ({_first_sentence(exc)})"
        ) from exc
    try:
        with _sigterm_as_sigint():
            yield Ranks(rank, world, local, backend=backend, control=control)
    finally:
        dist.destroy_process_group()


@contextlib.contextmanager
def _sigterm_as_sigint() -> Iterator[None]:
    """SIGTERM raises SIGINT, unless someone else already handles SIGTERM."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    if signal.getsignal(signal.SIGTERM) is not signal.SIG_DFL:
        yield
        return

    def forward(signum: int, frame: Any) -> None:
        signal.raise_signal(signal.SIGINT)

    previous = signal.signal(signal.SIGTERM, forward)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)

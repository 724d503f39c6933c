"""Per-phase timing of a training step (the benchmark's sample / forward / loss /
backward / optimizer split); free when no timings dict is given."""

from __future__ import annotations

import time

import torch


class PhaseClock:
    """``lap(name)`` adds the seconds since the previous lap to ``timings[name]``.

    On CUDA it synchronises first, so that a phase's kernels are counted in it
    rather than in whichever phase next waits for the GPU.
    """

    def __init__(self, device: torch.device, timings: dict[str, float] | None) -> None:
        self.timings = timings
        self.sync = device.type == "cuda" and timings is not None
        self.t = time.perf_counter()

    def lap(self, name: str) -> None:
        if self.timings is None:
            return
        if self.sync:
            torch.cuda.synchronize()
        now = time.perf_counter()
        self.timings[name] = self.timings.get(name, 0.0) + now - self.t
        self.t = now

"""One rank of a data-parallel test run, in its own process: ``python ddp_rank.py JOBS.json``.

JOBS.json is a list of jobs, run one after the other, each
``{"config": TrainConfig.to_dict(), "port": MASTER_PORT, "kill_at": n or null,
"report": path}``. The environment gives RANK, WORLD_SIZE, LOCAL_RANK and
MASTER_ADDR (the test plays rank 0 in its own process). ``kill_at``: this process
SIGKILLs itself inside its n-th loss computation of that job (after writing the time
to ``report + ".killed"``), like a rank that crashes. ``report``: where the job's
TrainResult summary (or error) is written as JSON.
"""

from __future__ import annotations

import json
import os
import signal
import sys
import time
from pathlib import Path
from typing import Any


class KillHook:
    """Wraps compute_loss; SIGKILLs this process in its ``kill_at``-th call."""

    def __init__(self, original: Any, kill_at: int | None, report: Path) -> None:
        self.original, self.kill_at, self.report, self.calls = original, kill_at, report, 0

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        self.calls += 1
        if self.kill_at is not None and self.calls == self.kill_at:
            Path(f"{self.report}.killed").write_text(repr(time.time()))
            os.kill(os.getpid(), signal.SIGKILL)
        return self.original(*args, **kwargs)


def main(jobs_file: str) -> None:
    from reloc_cli.errors import RelocError
    from reloc_cli.training import loop
    from reloc_cli.training.config import TrainConfig
    from reloc_cli.training.distributed import joined

    original = loop.compute_loss
    for job in json.loads(Path(jobs_file).read_text()):
        os.environ["MASTER_PORT"] = str(job["port"])
        report = Path(job["report"])
        loop.compute_loss = KillHook(original, job.get("kill_at"), report)
        config = TrainConfig.from_dict(job["config"])
        try:
            with joined("cpu", timeout_s=float(job.get("timeout_s", 300))) as ranks:
                result = loop.train(config, ranks=ranks)
            summary = {
                "iteration": result.iteration,
                "checkpoint_iteration": result.checkpoint_iteration,
                "interrupted": result.interrupted,
                "world_size": result.world_size,
                "final_loss": result.final_metrics.get("loss"),
            }
        except RelocError as exc:
            summary = {"error": str(exc)}
        report.write_text(json.dumps(summary))


if __name__ == "__main__":
    main(sys.argv[1])

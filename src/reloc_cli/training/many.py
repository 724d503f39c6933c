"""Many scenes at once: ``train_many`` runs one `reloc train` process per scene,
at most one per slot (a device, or a job slot on a device), and reports each.

- A scene trains in ``OUT/<scene file stem>/`` with its log in
  ``OUT/logs/<stem>.log`` (everything the process printed).
- Slots: slot i uses ``devices[i % len(devices)]``. A ``cuda:K`` slot runs its
  process with ``CUDA_VISIBLE_DEVICES=K`` and ``--device cuda``, so each process
  sees one GPU; CPU slots share the cores (``OMP_NUM_THREADS``, unless set).
- A failed scene (any non-zero exit) is reported with the last error line of its
  log; the others go on.
- Rerunning skips finished scenes (config.json records a result that was not
  interrupted and reached its iterations, or spent its time budget) and resumes
  unfinished ones (``--resume``), so an interrupted sweep continues where it stopped.
- Ctrl-C (or SIGTERM) is handed to every running process once: each writes a
  checkpoint and stops; no new scene starts.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

from reloc_cli.errors import CheckpointError, ConfigError
from reloc_cli.training.config import flat_options
from reloc_cli.training.run_folder import RunFolder

LOG_DIR = "logs"
INTERRUPTED_EXIT = 130
_POLL_S = 0.2


@dataclass(frozen=True)
class SceneJob:
    scene: Path
    run_dir: Path
    log: Path


@dataclass(frozen=True)
class SceneOutcome:
    """What happened to one scene.

    status: ``done`` (trained now), ``finished`` (already finished: skipped),
    ``failed``, ``interrupted`` (stopped by Ctrl-C with a checkpoint) or
    ``not started`` (the sweep was interrupted first).
    """

    job: SceneJob
    status: str
    device: str = ""
    seconds: float = 0.0
    iterations: int | None = None
    final_loss: float | None = None
    val_5cm5deg: float | None = None
    message: str = ""
    resumed: bool = False


def plan(scenes: Sequence[Path], out_root: Path) -> list[SceneJob]:
    """One job per scene file; two scene files with the same stem would share a folder."""
    by_stem: dict[str, Path] = {}
    jobs = []
    for scene in scenes:
        stem = Path(scene).stem
        if stem in by_stem:
            raise ConfigError(
                f"{by_stem[stem]} and {scene} would both train in {Path(out_root) / stem}; "
                f"rename one of them"
            )
        by_stem[stem] = Path(scene)
        jobs.append(
            SceneJob(Path(scene), Path(out_root) / stem, Path(out_root) / LOG_DIR / f"{stem}.log")
        )
    return jobs


def run_state(run_dir: Path, iterations: int | None = None) -> str:
    """``finished``, ``partial`` (a checkpoint to resume) or ``new``.

    Finished: config.json holds a result that was not interrupted and reached
    ``iterations`` (the requested ones, else the run's own), or spent its budget.
    """
    folder = RunFolder(run_dir)
    if not folder.has_checkpoint():
        return "new"
    try:
        stored = folder.stored()
        config = flat_options(stored.config)
        done = int(stored.result.get("iterations_done", 0))
        interrupted = stored.result.get("interrupted", True)
        target = iterations if iterations is not None else int(config.get("iterations", 0))
    except (CheckpointError, ValueError, TypeError):
        return "partial"
    if not stored.result or interrupted:
        return "partial"
    timed = config.get("minutes") is not None or config.get("cap_minutes") is not None
    if timed and iterations is None:  # the clock may have ended it before its steps
        return "finished"
    return "finished" if done >= target else "partial"


def summarize(job: SceneJob) -> dict[str, Any]:
    """Iterations, final loss and best validation of a run folder (what exists)."""
    folder = RunFolder(job.run_dir)
    out: dict[str, Any] = {}
    try:
        result = folder.stored().result
    except CheckpointError:
        result = {}
    out["iterations"] = result.get("iterations_done")
    best = result.get("best_validation") or {}
    out["val_5cm5deg"] = best.get("val_5cm5deg") if isinstance(best, dict) else None
    try:
        last = folder.last_training_metrics()
    except Exception:  # a foreign or torn log: no loss to show
        last = None
    out["final_loss"] = last.get("loss") if last else None
    return out


def last_error_line(log: Path) -> str:
    """The last line of a log that says ``error`` (else its last line)."""
    try:
        lines = [line.strip() for line in log.read_text(errors="replace").splitlines()]
    except OSError:
        return "no log"
    lines = [line for line in lines if line]
    for line in reversed(lines):
        if "error" in line.lower():
            return line
    return lines[-1] if lines else "no output"


def _slot_launch(device: str, env: dict[str, str]) -> tuple[str, dict[str, str]]:
    """The --device a slot's process gets, and its environment."""
    if device.startswith("cuda:"):
        index = device.split(":", 1)[1]
        if not index.isdigit():
            raise ConfigError(f"--devices: {device!r} is not cuda:N")
        return "cuda", {**env, "CUDA_VISIBLE_DEVICES": index}
    return device, env


def train_many(
    jobs: Sequence[SceneJob],
    devices: Sequence[str],
    slots: int,
    train_args: Sequence[str],
    iterations: int | None = None,
    on_event: Callable[[str, SceneJob, SceneOutcome | None], None] | None = None,
) -> list[SceneOutcome]:
    """Train every job, ``slots`` processes at a time; outcomes in the jobs' order.

    ``train_args``: `reloc train` options shared by all scenes (not --out, --device,
    --resume). ``iterations``: the requested --iterations (for skipping finished
    runs). ``on_event(kind, job, outcome)``: kind is start, skip or end.
    """
    if slots < 1:
        raise ConfigError(f"--jobs must be at least 1, got {slots}")
    if not devices:
        raise ConfigError("--devices names no device")
    base_env = dict(os.environ)
    cpu_slots = sum(1 for i in range(slots) if not devices[i % len(devices)].startswith("cuda"))
    if "OMP_NUM_THREADS" not in base_env and cpu_slots:
        base_env["OMP_NUM_THREADS"] = str(max(1, (os.cpu_count() or 1) // cpu_slots))
    outcomes: dict[int, SceneOutcome] = {}
    pending: list[tuple[int, SceneJob, bool]] = []
    for i, job in enumerate(jobs):
        state = run_state(job.run_dir, iterations)
        if state == "finished":
            outcome = SceneOutcome(
                job, "finished", message="finished earlier: skipped", **summarize(job)
            )
            outcomes[i] = outcome
            if on_event:
                on_event("skip", job, outcome)
        else:
            pending.append((i, job, state == "partial"))
    running: dict[int, tuple[subprocess.Popen, int, SceneJob, bool, float, TextIO, str]] = {}
    stop = {"signal": 0}

    def forward(signum: int, frame: Any) -> None:
        stop["signal"] = signum
        for proc, *_ in running.values():
            if proc.poll() is None:
                proc.send_signal(signum)

    handlers: dict[int, Any] = {}
    if threading.current_thread() is threading.main_thread():
        handlers = {s: signal.signal(s, forward) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        while pending or running:
            for slot in range(slots):
                if slot in running or not pending or stop["signal"]:
                    continue
                i, job, resume = pending.pop(0)
                device, env = _slot_launch(devices[slot % len(devices)], base_env)
                command = [
                    sys.executable, "-m", "reloc_cli", "train", str(job.scene),
                    "--out", str(job.run_dir), "--device", device, "--quiet",
                    *train_args, *(["--resume"] if resume else []),
                ]  # fmt: skip
                job.log.parent.mkdir(parents=True, exist_ok=True)
                log = job.log.open("a")
                log.write(f"$ {' '.join(command)}\n")
                log.flush()
                proc = subprocess.Popen(
                    command, stdout=log, stderr=subprocess.STDOUT, env=env, start_new_session=True
                )
                running[slot] = (
                    proc,
                    i,
                    job,
                    resume,
                    time.perf_counter(),
                    log,
                    devices[slot % len(devices)],
                )
                if on_event:
                    on_event("start", job, None)
            if not pending and not running:
                break
            if stop["signal"] and not running:
                break
            time.sleep(_POLL_S)
            for slot, (proc, i, job, resume, t0, log, device) in list(running.items()):
                code = proc.poll()
                if code is None:
                    continue
                log.close()
                del running[slot]
                outcome = _outcome(job, code, device, time.perf_counter() - t0, resume)
                outcomes[i] = outcome
                if on_event:
                    on_event("end", job, outcome)
    finally:
        for sig, handler in handlers.items():
            signal.signal(sig, handler)
    for i, job, _ in pending:
        outcomes[i] = SceneOutcome(job, "not started", message="the sweep was interrupted")
    return [outcomes[i] for i in range(len(jobs))]


def _outcome(job: SceneJob, code: int, device: str, seconds: float, resumed: bool) -> SceneOutcome:
    facts = summarize(job)
    if code == 0:
        return SceneOutcome(job, "done", device, seconds, resumed=resumed, **facts)
    if code == INTERRUPTED_EXIT:
        return SceneOutcome(
            job, "interrupted", device, seconds, message="checkpoint kept; rerun to resume",
            resumed=resumed, **facts,
        )  # fmt: skip
    return SceneOutcome(
        job, "failed", device, seconds, message=last_error_line(job.log), resumed=resumed, **facts
    )

"""`reloc train --nproc N`: start torchrun for the user, with the same options.

The command line is rebuilt from the options the user gave (click's parameter
sources), so the N processes parse exactly what one process would, recipe and
defaults included. torchrun runs in its own session: a Ctrl-C (or a SIGTERM) of
this process is handed to it once, and torchrun hands it to every rank, which all
stop after the same step (``training.distributed``).

torchrun is PyTorch's own (``torch.distributed.run``), started as ``python -m
reloc_cli.cli.torchrun ARGS`` (``agent_main``): the same launcher, but without its
log lines and the Python traceback it ends with when a rank fails; the rank that
failed first, and how, is handed back in one line for the CLI's error instead.
"""

from __future__ import annotations

import logging
import os
import signal
import subprocess
import sys
import tempfile
import threading
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
import typer
from torch.distributed import run as torch_run
from torch.distributed.elastic.multiprocessing import SignalException
from torch.distributed.elastic.multiprocessing.errors import ChildFailedError

from reloc_cli.devices import resolve_device
from reloc_cli.errors import ConfigError, RelocError
from reloc_cli.training.checkpoint import read_checkpoint
from reloc_cli.training.run_folder import RunFolder

TORCHRUN = (sys.executable, "-m", "reloc_cli.cli.torchrun")
REPORT_ENV = "RELOC_TORCHRUN_REPORT"  # where agent_main writes its one line


def given_args(ctx: Any, skip: Iterable[str] = ()) -> list[str]:
    """The arguments and options of ``ctx`` that came from the command line (or the
    environment), as command-line words; ``skip`` names parameters to leave out."""
    skipped = set(skip)
    arguments: list[str] = []
    options: list[str] = []
    for param in ctx.command.params:
        name = param.name
        if name is None or name in skipped or name not in ctx.params:
            continue
        source = ctx.get_parameter_source(name)
        if source is None or source.name not in ("COMMANDLINE", "ENVIRONMENT"):
            continue
        value = ctx.params[name]
        if param.param_type_name == "argument":
            values = value if isinstance(value, list | tuple) else [value]
            arguments += [str(v) for v in values]
        elif getattr(param, "is_flag", False):
            secondary = getattr(param, "secondary_opts", [])
            if value:
                options.append(param.opts[0])
            elif secondary:
                options.append(secondary[0])
        elif value is not None:
            options.append(f"{param.opts[0]}={value}")
    return arguments + options


def torchrun_command(nproc: int, module_args: list[str]) -> list[str]:
    """torchrun ``--standalone --nproc-per-node N -m reloc_cli ...`` (through ``agent_main``)."""
    return [*TORCHRUN, "--standalone", f"--nproc-per-node={nproc}", "-m", "reloc_cli", *module_args]


@dataclass(frozen=True)
class Launch:
    """How a torchrun launch ended: its exit code, whether this process was interrupted
    (Ctrl-C or SIGTERM handed on), and the rank that failed first (one line; "" if none)."""

    code: int
    interrupted: bool = False
    failure: str = ""


def run_torchrun(command: list[str], env: dict[str, str] | None = None) -> Launch:
    """Run torchrun in its own session, forwarding SIGINT and SIGTERM to it."""
    with tempfile.TemporaryDirectory(prefix="reloc-torchrun-") as tmp:
        report = Path(tmp) / "failure.txt"
        proc = subprocess.Popen(
            command, env={**(env or os.environ), REPORT_ENV: str(report)}, start_new_session=True
        )
        interrupted = False

        def forward(signum: int, frame: Any) -> None:
            nonlocal interrupted
            interrupted = True
            proc.send_signal(signum)

        handlers: dict[int, Any] = {}
        if threading.current_thread() is threading.main_thread():
            handlers = {s: signal.signal(s, forward) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            while True:
                try:
                    code = proc.wait()
                    break
                except KeyboardInterrupt:  # a handler installed by someone else
                    interrupted = True
                    proc.send_signal(signal.SIGINT)
        finally:
            for sig, handler in handlers.items():
                signal.signal(sig, handler)
        failure = report.read_text().strip() if report.is_file() else ""
    return Launch(code, interrupted, failure)


def torchrun_env(nproc: int, threads: int | None) -> dict[str, str]:
    """The environment of the launch: OMP_NUM_THREADS as --threads, or the CPU's cores
    shared between the processes (torchrun would set 1), unless the user set it."""
    env = dict(os.environ)
    if "OMP_NUM_THREADS" not in env:
        env["OMP_NUM_THREADS"] = str(threads or max(1, (os.cpu_count() or 1) // nproc))
    return env


def launch_train(
    ctx: Any, nproc: int, device: str, threads: int | None, scene: Path, out: Path
) -> None:
    """`reloc train --nproc N`: this command under torchrun with N processes; exit as they did."""
    if resolve_device(device).type == "cuda" and nproc > torch.cuda.device_count():
        raise ConfigError(
            f"--nproc {nproc} on CUDA needs {nproc} GPUs; torch sees {torch.cuda.device_count()}"
        )
    command = torchrun_command(nproc, ["train", *given_args(ctx, skip=("nproc",))])
    launch = run_torchrun(command, torchrun_env(nproc, threads))
    if launch.code == 0:
        return
    if launch.interrupted:  # rank 0 has said where the checkpoint is
        raise typer.Exit(code=130)
    checkpoint = RunFolder(out).checkpoint
    try:
        kept = f"the last checkpoint (iteration {int(read_checkpoint(checkpoint)['iteration'])}) in {checkpoint} is kept"
    except RelocError:
        kept = "no checkpoint was written"
    what = launch.failure or f"torchrun exit code {launch.code}"
    raise RelocError(
        f"data-parallel training failed: {what}; {kept}; continue with: "
        f"reloc train {scene} --out {out} --resume --nproc {nproc}"
    )


def agent_main(argv: list[str]) -> int:
    """torchrun's main with ``argv``; on a failed rank, one line in $RELOC_TORCHRUN_REPORT
    (which rank failed first: its exit code or signal) instead of torchrun's log lines
    and traceback. Exit codes: 0, 1 (a rank failed, or torchrun could not start them),
    128 + the signal that stopped torchrun."""
    report = os.environ.pop(REPORT_ENV, None)  # not handed on to the ranks
    quiet = logging.getLogger("torch.distributed.elastic")
    quiet.addHandler(logging.NullHandler())
    quiet.propagate = False

    try:
        torch_run.main(argv)
    except ChildFailedError as exc:
        rank, failure = exc.get_first_failure()
        how = (
            f"was stopped by signal {-failure.exitcode} ({failure.signal_name()})"
            if failure.exitcode < 0
            else f"exited with code {failure.exitcode}"
        )
        _report(report, f"rank {rank} {how}")
        return 1
    except SignalException as exc:  # the ranks were handed the signal and have stopped
        return 128 + int(exc.sigval)
    except Exception as exc:  # a rendezvous or start-up failure, in torchrun's words
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        _report(report, f"torchrun could not run the processes: {first}")
        return 1
    return 0


def _report(path: str | None, line: str) -> None:
    if path:
        Path(path).write_text(line + "\n")
    else:
        print(f"error: {line}", file=sys.stderr)


if __name__ == "__main__":
    sys.exit(agent_main(sys.argv[1:]))

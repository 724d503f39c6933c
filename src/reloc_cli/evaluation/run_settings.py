"""How a run was made, for the HTML report: its run folder's config.json and training
curves, and its side file's solver settings.

The run folder is the side file's ``model`` (a folder, or a checkpoint's folder),
else the pose file's folder when it holds a config.json.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from reloc_cli.errors import CheckpointError
from reloc_cli.evaluation.curves import TrainingCurves, read_training_curves
from reloc_cli.evaluation.report import RunReport
from reloc_cli.evaluation.runs import read_side_file
from reloc_cli.training.config import TrainConfig, flat_options
from reloc_cli.training.run_folder import CONFIG_NAME, METRICS_NAME, RunFolder


@dataclass(frozen=True)
class RunInfo:
    """What the run folder and side files say about how a run was made."""

    folder: Path | None
    note: str
    config: dict[str, Any]
    meta: dict[str, Any]
    side: dict[str, Any]
    curves: TrainingCurves | None
    result: dict[str, Any] = field(default_factory=dict)  # config.json's "result" (when done)


def run_info(run: RunReport) -> RunInfo:
    """The run folder is the side file's ``model`` (a folder, or a checkpoint's folder),
    else the pose file's folder when it holds a config.json."""
    sides = [s.meta for s in run.scene_sources.values() if s.meta]
    if not sides:
        sides = [m for m in (read_side_file(p) for p in run.sources) if m]
    side = sides[0] if sides else {}
    candidates = []
    model = side.get("model")
    if isinstance(model, str) and model:
        candidates.append(RunFolder.of(Path(model)))
    candidates += [RunFolder(p.parent) for p in run.sources]
    found = next((c for c in candidates if c.has_config()), None)
    if found is None:
        where = f" (the side file names {model})" if model else ""
        return RunInfo(None, f"no run folder with {CONFIG_NAME} found{where}", {}, {}, side, None)
    folder = found.path
    try:
        stored = found.stored()
    except CheckpointError as exc:
        return RunInfo(folder, exc.message, {}, {}, side, None)
    try:
        curves = read_training_curves(folder)
    except Exception as exc:  # a corrupt log must not cost the whole report
        return RunInfo(
            folder, f"{METRICS_NAME} is unreadable ({exc})", stored.config, stored.meta, side, None
        )
    return RunInfo(folder, "", stored.config, stored.meta, side, curves, stored.result)


def _loss_terms(config: Mapping[str, Any], result: Mapping[str, Any]) -> str:
    """``term x weight [first, last): what`` per term, from config.json's result or,
    while training runs, from the config itself (``TrainConfig.loss_terms``)."""
    terms = result.get("loss_terms")
    if not isinstance(terms, list):
        try:
            terms = TrainConfig.from_dict(dict(config)).loss_terms()
        except Exception:  # an older or foreign config: say what is readable
            return str(config.get("loss", "?"))
    out = []
    for t in terms:
        if not isinstance(t, dict):
            continue
        first, last = (t.get("iterations") or [None, None])[:2]
        out.append(
            f"{t.get('term')} x {t.get('weight')} for iterations [{first:,}, {last:,}): "
            f"{t.get('what')}"
            if isinstance(first, int) and isinstance(last, int)
            else f"{t.get('term')} x {t.get('weight')}: {t.get('what')}"
        )
    return f"{config.get('loss', '?')}: " + "; ".join(out)


def settings_rows(info: RunInfo) -> list[tuple[str, str]]:
    c, m, s = flat_options(info.config), info.meta, info.side
    rows: list[tuple[str, str]] = []
    if info.folder is not None:
        rows.append(("run folder", str(info.folder)))
    if s.get("method") and s.get("method") != "network":
        rows.append(("method", str(s.get("method"))))
    if c:
        rows += [
            ("recipe", str(c.get("recipe", "?"))),
            ("loss terms and weights", _loss_terms(c, info.result)),
        ]
        warm = c.get("warm_iterations") or 0
        rows.append(
            (
                "warm start",
                f"{warm:,} iterations, lambda_tri {c.get('lambda_tri')} px/m" if warm else "off",
            )
        )
        trained = s.get("iteration", info.result.get("iterations_done"))
        its = f"{c.get('iterations', 0):,}"
        text = f"{trained:,} of {its}" if isinstance(trained, int) else its
        if c.get("minutes"):
            text += f" (schedule over a {c['minutes']} min budget)"
        elif c.get("cap_minutes"):
            text += f" (or a {c['cap_minutes']} min cap)"
        seconds = info.result.get("train_seconds")
        if isinstance(seconds, int | float):
            text += f", {seconds:.0f} s of training"
        if info.result.get("interrupted"):
            text += ", interrupted"
        rows.append(("iterations", text))
        precision = str(c.get("precision", "?"))
        if info.result.get("precision") and info.result["precision"] != precision:
            precision += f" (ran as {info.result['precision']})"
        rows.append(("precision", precision))
        rows.append(("network", f"{c.get('arch')}, output scale {c.get('output_scale')}"))
        size = (
            f"{m.get('image_width')}x{m.get('image_height')}"
            if m
            else f"height {c.get('image_height')}"
        )
        crop = c.get("crop_size")
        rows.append(("input", size + (f", crops {crop[0]}x{crop[1]}" if crop else "")))
        rows.append(
            (
                "optimiser",
                f"Adam lr {c.get('lr')}, {c.get('lr_schedule')} schedule, warm-up "
                f"{c.get('warmup_iterations')}, batch {c.get('batch_size')}",
            )
        )
        rows.append(("training seed / device", f"{c.get('seed')} / {c.get('device')}"))
        if m.get("num_train_frames") is not None:
            rows.append(("training frames", str(m.get("num_train_frames"))))
        if c.get("val_frames"):
            best = info.result.get("best_validation") or {}
            text = f"{c['val_frames']} frames held out, every {c.get('val_every')} steps"
            if isinstance(best.get("val_5cm5deg"), int | float):
                text += f"; best {100 * best['val_5cm5deg']:.1f}% within 5cm, 5° (best.pt)"
            rows.append(("validation", text))
    if s:
        opts = s.get("solver_options") or {}
        text = ", ".join(f"{k} {v}" for k, v in opts.items())
        rows.append(("solver", f"{s.get('solver', '?')}: {text}" if text else str(s.get("solver"))))
        rows.append(("localize seed / device", f"{s.get('seed')} / {s.get('device')}"))
        timing = s.get("timing") or {}
        if timing:
            rows.append(
                (
                    "localize time",
                    f"median network {timing.get('median_network_ms')} ms, solver "
                    f"{timing.get('median_solver_ms')} ms per frame",
                )
            )
    return rows

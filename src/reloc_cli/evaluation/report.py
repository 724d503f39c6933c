"""`reloc report` as a library call: runs + ground truth -> per-scene statistics."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from reloc_cli.errors import ConfigError, InputError
from reloc_cli.evaluation.errors import (
    NOT_LOCALIZED,
    FrameError,
    check_unique,
    frame_errors,
    line_of,
)
from reloc_cli.evaluation.runs import (
    GroundTruth,
    PoseSource,
    SceneLoader,
    assign_scenes,
    discover_run,
    load_pose_ground_truth,
    load_scene_ground_truth,
    run_labels,
    scene_paths_from_side_files,
    side_file,
)
from reloc_cli.evaluation.summary import (
    COMPLETE,
    RunSummary,
    Threshold,
    summarize,
    with_default,
)
from reloc_cli.localization.pose_file import PoseRecord, read_pose_file


@dataclass(frozen=True)
class ReportConfig:
    """What to report.

    runs: pose files or run folders (one column each).
    scenes: prepared scene files whose ``split`` frames are the ground truth.
    gt_files: plain pose files with true cam_from_world (scene = file stem).
        With neither scenes nor gt_files, the scene files named by the runs' side
        files are used.
    extra_thresholds: reported after the paper's 5cm/5°, which always comes first.
    labels: column labels, one per run (default: folder name or file stem).
    allow_extra: ignore frames of a run that are not in the ground truth (each
        run gets a note) instead of failing on the first one.
    """

    runs: tuple[Path, ...]
    scenes: tuple[Path, ...] = ()
    gt_files: tuple[Path, ...] = ()
    split: str = "test"
    extra_thresholds: tuple[Threshold, ...] = ()
    labels: tuple[str, ...] | None = None
    allow_extra: bool = False


@dataclass(frozen=True)
class RunReport:
    """One run scored: ``errors`` has one entry per ground-truth frame.

    poses: (scene, frame name) -> the run's record of that frame (absent when missing).
    scene_sources: scene -> the pose file (and side file content) that holds it.
    """

    label: str
    sources: tuple[Path, ...]
    errors: tuple[FrameError, ...]
    summary: RunSummary
    notes: tuple[str, ...]
    poses: Mapping[tuple[str, str], PoseRecord] = field(default_factory=dict)
    scene_sources: Mapping[str, PoseSource] = field(default_factory=dict)


@dataclass(frozen=True)
class Report:
    """Rows are ``scenes`` (ground-truth order) then Complete; columns are ``runs``.

    ground_truth: what the runs were scored against, one per scene, in ``scenes`` order.
    arbitrary_units: scenes whose poses are in arbitrary map units (`reloc map`
    without a scale): their translation errors are not metres, so no metric
    threshold applies to them (nor to a Complete row that pools them).
    """

    thresholds: tuple[Threshold, ...]
    scenes: tuple[str, ...]
    split: str | None
    runs: tuple[RunReport, ...]
    ground_truth: tuple[GroundTruth, ...] = ()
    arbitrary_units: tuple[str, ...] = ()


def load_ground_truth(
    config: ReportConfig, sources: Sequence[PoseSource], loader: SceneLoader | None = None
) -> list[GroundTruth]:
    scene_paths = list(config.scenes)
    if not scene_paths and not config.gt_files:
        scene_paths = scene_paths_from_side_files(sources)
    gts = [load_scene_ground_truth(p, config.split, loader) for p in scene_paths]
    gts += [load_pose_ground_truth(p) for p in config.gt_files]
    seen: dict[str, Path] = {}
    for gt in gts:
        if gt.scene == COMPLETE:
            raise ConfigError(f"a scene may not be called {COMPLETE!r}", gt.source)
        if gt.scene in seen:
            raise ConfigError(
                f"scene {gt.scene!r} is given twice: {seen[gt.scene]} and {gt.source}"
            )
        seen[gt.scene] = gt.source
    return gts


def _check_split(src: PoseSource, split: str) -> None:
    run_split = src.meta.get("split")
    if run_split and run_split != split:
        raise ConfigError(
            f"these poses are of the {run_split!r} split, the report scores {split!r}: "
            f"pass --split {run_split}",
            side_file(src.path),
        )


def _extra_frames(
    records: list[PoseRecord], gt: GroundTruth, src: PoseSource, allow_extra: bool
) -> list[str]:
    """Names in the run but not in the ground truth: an error unless allowed."""
    extra = [r.name for r in records if r.name not in gt.cam_from_world]
    if extra and not allow_extra:
        name = extra[0]
        where = (
            f"it is a {gt.other_splits[name]!r} frame, the report scores {gt.split!r}"
            if name in gt.other_splits
            else "no such frame"
        )
        more = f" ({len(extra) - 1} more)" if len(extra) > 1 else ""
        raise InputError(
            f"frame {name!r} is not in the ground truth of scene {gt.scene!r}: {where}{more} "
            "(--allow-extra ignores such frames)",
            src.path,
            line_of(src.path, name),
        )
    return extra


@dataclass
class _Scored:
    errors: list[FrameError] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    poses: dict[tuple[str, str], PoseRecord] = field(default_factory=dict)
    by_scene: dict[str, PoseSource] = field(default_factory=dict)


def _score_run(sources: list[PoseSource], gts: list[GroundTruth], config: ReportConfig) -> _Scored:
    """Every ground-truth frame's error for one run, notes on missing or ignored frames,
    and the run's records of the ground-truth frames."""
    by_scene = assign_scenes(sources, gts)
    scored = _Scored(by_scene=dict(by_scene))
    errors, notes = scored.errors, scored.notes
    for gt in gts:
        src = by_scene.get(gt.scene)
        split = f"{gt.split} " if gt.split else ""
        if src is None:
            records: list[PoseRecord] = []
            notes.append(
                f"{gt.scene}: no pose file; its {len(gt.cam_from_world)} {split}frames "
                f"count as {NOT_LOCALIZED}"
            )
        else:
            if gt.split is not None:
                _check_split(src, gt.split)
            records = read_pose_file(src.path)
            check_unique(records, src.path)
            extra = _extra_frames(records, gt, src, config.allow_extra)
            if extra:
                notes.append(
                    f"{gt.scene}: ignored {len(extra)} frames of {src.path} not in the ground truth"
                )
        scene_errors = frame_errors(
            records, gt.cam_from_world, gt.scene, source=src.path if src else None, allow_extra=True
        )
        scored.poses.update({(gt.scene, r.name): r for r in records if r.name in gt.cam_from_world})
        missing = sum(e.missing for e in scene_errors)
        if src is not None and missing:
            notes.append(
                f"{gt.scene}: {missing} of {len(scene_errors)} {split}frames missing from "
                f"{src.path}, counted as {NOT_LOCALIZED}"
            )
        errors += scene_errors
    return scored


def build_report(config: ReportConfig, scene_loader: SceneLoader | None = None) -> Report:
    """Score every run against the ground truth; see ReportConfig.

    scene_loader: reads a scene file into SceneData (default
    ``reloc_cli.scene.io.load_scene``); tests pass a stand-in.
    """
    if not config.runs:
        raise ConfigError("no runs to report")
    labels = run_labels(config.runs, config.labels)
    run_sources = [discover_run(r) for r in config.runs]
    gts = load_ground_truth(config, [s for srcs in run_sources for s in srcs], scene_loader)
    thresholds = with_default(config.extra_thresholds)
    runs = []
    for label, sources in zip(labels, run_sources, strict=True):
        scored = _score_run(sources, gts, config)
        runs.append(
            RunReport(
                label=label,
                sources=tuple(s.path for s in sources),
                errors=tuple(scored.errors),
                summary=summarize(scored.errors, thresholds),
                notes=tuple(scored.notes),
                poses=scored.poses,
                scene_sources=scored.by_scene,
            )
        )
    splits = {gt.split for gt in gts}
    return Report(
        thresholds=thresholds,
        scenes=tuple(gt.scene for gt in gts),
        split=splits.pop() if len(splits) == 1 else None,
        runs=tuple(runs),
        ground_truth=tuple(gts),
        arbitrary_units=tuple(gt.scene for gt in gts if gt.units == "arbitrary"),
    )

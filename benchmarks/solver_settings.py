"""5cm/5° on a run's validation frames for each test-time solver setting (never the test split).

    python benchmarks/solver_settings.py RUN/best.pt SCENE.h5 --val-frames 20 \
        --thresholds 2,3,5,7.5,10,15 --hypotheses 256 --refine-rounds 8 \
        --refine fixed,adaptive --seeds 3

Localizes the run's own validation frames (``validation_frames`` with the same
count: whole blocks of consecutive training frames the run never trained on)
with the network as `reloc localize` runs it, once per inlier threshold (pixels
of the network input: at a lower input height one pixel covers more of the
image), hypothesis count, refinement depth and refinement kind (``fixed`` at the
threshold, or ``adaptive``: ``SolverOptions.adaptive_refine``), and prints the 5cm/5° share and
the median errors of each setting. For choosing `localize`'s defaults by
validation rather than by the test split.
"""

from __future__ import annotations

import itertools
import time

from val_run import load_val_run, run_parser

from reloc_cli.solver.base import SolverOptions
from reloc_cli.training.validation import Validator


def _numbers(text: str, kind: type) -> list:
    return [kind(v) for v in text.split(",") if v.strip()]


def main() -> None:
    parser = run_parser(__doc__)
    parser.add_argument("--thresholds", default="2,3,5,7.5,10,15")
    parser.add_argument("--hypotheses", default="256")
    parser.add_argument("--refine-rounds", default="8")
    parser.add_argument("--refine", default="fixed,adaptive", help="fixed, adaptive or both")
    parser.add_argument("--seeds", type=int, default=1, help="RANSAC seeds per setting")
    args = parser.parse_args()
    run = load_val_run(args)
    model, device = run.model, run.device
    frames = [run.scene.frames[int(f)] for f in run.val_index]
    print(
        f"{args.checkpoint}: input height {model.image_height}, "
        f"{len(frames)} validation frames, {args.seeds} RANSAC seed(s) per setting"
    )
    print(f"{'threshold px':>12s} {'hyps':>5s} {'refine':>6s} {'kind':>8s} {'5cm/5°':>7s} "
          f"{'median t':>9s} {'median R':>9s} {'failed':>6s} {'s/frame':>8s}")  # fmt: skip
    grid = itertools.product(
        _numbers(args.thresholds, float),
        _numbers(args.hypotheses, int),
        _numbers(args.refine_rounds, int),
        _numbers(args.refine, str),
    )
    validator = None
    for threshold, hypotheses, rounds, kind in grid:
        if kind not in ("fixed", "adaptive"):
            parser.error(f"--refine takes fixed and/or adaptive, got {kind!r}")
        options = SolverOptions(
            hypotheses=hypotheses,
            threshold_px=threshold,
            refine_rounds=rounds,
            adaptive_refine=kind == "adaptive",
        )
        for seed in range(args.seeds):
            if validator is None:
                validator = Validator(frames, model.image_height, device, options, seed)
            validator.options, validator.seed = options, seed
            start = time.perf_counter()
            result = validator(model.net)
            per_frame = (time.perf_counter() - start) / max(len(frames), 1)
            print(
                f"{threshold:12g} {hypotheses:5d} {rounds:6d} {kind:>8s} "
                f"{100 * result.within_5cm_5deg:6.1f}% {100 * result.median_t_m:7.1f}cm "
                f"{result.median_r_deg:8.2f}° {result.failed:6d} {per_frame:8.3f}"
            )


if __name__ == "__main__":
    main()

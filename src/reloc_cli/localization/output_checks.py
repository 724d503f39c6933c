"""What ``localize`` checks before it loads a model: where it writes (docs/reliability.md).

The pose file and its side file may be none of the command's inputs (the scene
file, the checkpoint, a query image), ``--overwrite`` or not; their folder must
be writable now, so that no localization is computed and then lost; temporaries
of an earlier, killed write are removed. (Without ``--overwrite`` an existing
pose file is refused earlier, in ``config.check_config``.)
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

from reloc_cli.atomic import remove_stale_temporaries
from reloc_cli.outputs import check_output_file
from reloc_cli.training.run_folder import checkpoint_path


def check_pose_outputs(
    out: Path,
    side_file: Path,
    scene: Path | None,
    model: Path | None,
    images: Iterable[Path],
) -> None:
    """Refuse outputs that are inputs or cannot be written; see the module docstring.
    ``model`` is None for ``--method sift``, which reads no checkpoint."""
    inputs: list[tuple[str, Path]] = []
    if model is not None:
        inputs.append(("model checkpoint", checkpoint_path(Path(model))))
    if scene is not None:
        inputs.append(("scene file", Path(scene)))
    inputs += [("query image", Path(p)) for p in images]
    for path, option in ((Path(out), "--out"), (Path(side_file), "the side file of --out")):
        check_output_file(path, option, inputs=inputs, overwrite=True)
        remove_stale_temporaries(path)

"""What ``prepare`` checks before its work: where it writes, and the frames it read.

- The scene file (``--out``): not a folder, not a file of the dataset or another
  input, not an existing file of another kind unless ``--overwrite``, and its
  folder writable now. Temporaries of an earlier, killed write are removed.
- The COLMAP work folder: not a file, not the dataset folder (nor above it),
  not a folder holding COLMAP files that an earlier prepare did not make (they
  would be cleared), and writable now.
- Image names: printable ASCII without spaces, because COLMAP's pair lists and
  the pose files are space separated; checked right after reading the dataset,
  before any image is decoded.
- Every image is decoded fully (``imagecheck.verify_image``), so that a truncated
  or damaged file fails here, named, rather than as a libjpeg warning in training.
"""

from __future__ import annotations

from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from reloc_cli.atomic import remove_stale_temporaries
from reloc_cli.data.frame import Frame
from reloc_cli.data.imagecheck import verify_image
from reloc_cli.errors import InputError, OutputError
from reloc_cli.filekind import is_scene_file
from reloc_cli.outputs import check_output_file, is_within, probe_folder

WORKDIR_MARKER = "fingerprint.json"
"""The file an earlier prepare leaves in its work folder (``covis_colmap.FINGERPRINT``)."""
WORKDIR_FILES = ("database.db", "model", "pairs.txt")
"""What prepare writes or clears in a work folder."""


def check_scene_output(
    out: Path,
    dataset: Path,
    other_inputs: list[tuple[str, Path | None]],
    overwrite: bool,
) -> None:
    """The checks on ``--out`` listed in the module docstring; removes stale temporaries."""
    check_output_file(
        Path(out),
        "--out",
        inputs=[(role, Path(p)) for role, p in other_inputs if p is not None],
        input_folders=[("dataset", Path(dataset))],
        own=is_scene_file,
        own_name="reloc scene file",
        overwrite=overwrite,
    )
    remove_stale_temporaries(out)


def check_workdir(workdir: Path, dataset: Path, option_given: bool) -> None:
    """The checks on the COLMAP work folder listed in the module docstring."""
    workdir = Path(workdir)
    option = "--workdir" if option_given else "the COLMAP work folder"
    if workdir.exists() and not workdir.is_dir():
        raise OutputError(f"{option} {workdir} is a file, expected a folder")
    if is_within(dataset, workdir):
        raise OutputError(
            f"{option} {workdir} holds the dataset {dataset}; prepare would write and clear "
            "COLMAP files in it: choose another --workdir"
        )
    if workdir.is_dir() and not (workdir / WORKDIR_MARKER).is_file():
        foreign = [name for name in WORKDIR_FILES if (workdir / name).exists()]
        if foreign:
            raise OutputError(
                f"{option} {workdir} holds {foreign[0]} but no {WORKDIR_MARKER}: not a work "
                "folder of `reloc prepare`, and prepare would replace it; choose another --workdir"
            )
    probe_folder(workdir, workdir)


def _bad_character(name: str) -> str | None:
    for ch in name:
        if ch.isspace():
            return "a space" if ch == " " else f"a whitespace character {ch!r}"
        if not ch.isascii():
            return f"the non-ASCII letter {ch!r}"
        if not ch.isprintable():
            return f"the control character {ch!r}"
    return None


def check_names(frames: list[Frame], dataset: Path) -> None:
    """Frame names and image paths (relative to the dataset) in printable ASCII, no spaces."""
    root = Path(dataset).resolve()
    for frame in frames:
        image = Path(frame.image_path)
        try:
            relative = image.resolve().relative_to(root).as_posix()
        except ValueError:
            relative = image.name
        for label, name in (("image name", relative), ("frame name", frame.name)):
            bad = _bad_character(name)
            if bad is not None:
                raise InputError(
                    f"{label} {name!r} has {bad}: reloc takes image names in plain ASCII without "
                    "spaces (COLMAP's pair lists and pose files are space separated); "
                    "rename the file",
                    image,
                )


def verify_images(
    frames: list[Frame],
    threads: int,
    progress: Callable[[int, int], None] | None = None,
) -> None:
    """Decode every frame's image fully; the first damaged one raises InputError naming it."""
    paths = [Path(f.image_path) for f in frames]
    done = 0
    pool = ThreadPoolExecutor(max_workers=max(1, threads))
    try:
        for _ in pool.map(verify_image, paths):
            done += 1
            if progress is not None:
                progress(done, len(paths))
    finally:
        pool.shutdown(wait=True, cancel_futures=True)  # the first error stops the rest

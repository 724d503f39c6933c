"""Checks on an output location, made before a command starts its work.

Every command that writes calls these first, so that a result is never
computed and then lost to a folder it cannot write, and never written over a
file the user did not mean to lose. The rules (docs/reliability.md):

- never replace a file that is an input of the same command, ``--overwrite`` or not;
- without ``--overwrite``, never replace an existing file that is not the
  command's own output type (a reloc scene file, a pose file of localize);
- the folder an output goes to must be writable now: a probe file is created
  and removed in it (or in its nearest existing parent, when the folder is yet
  to be made), which is the one test that also holds for root, for whom
  permission bits do not count.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Callable, Iterable
from pathlib import Path

from reloc_cli.atomic import write_error
from reloc_cli.errors import OutputError
from reloc_cli.filekind import describe


def _nearest_existing(path: Path) -> Path:
    for candidate in [path, *path.parents]:
        if candidate.exists():
            return candidate
    return Path(path.anchor or ".")


def probe_folder(folder: Path, target: Path) -> None:
    """Create and remove a temporary file where ``folder`` is (or would be made).

    Raises OutputError naming ``target`` when a file stands where a folder is
    needed, or the folder cannot be written (permission, read-only file system).
    """
    folder = Path(folder)
    existing = _nearest_existing(folder)
    if not existing.is_dir():
        raise OutputError(f"cannot write {target}: {existing} is a file, not a folder")
    try:
        fd, name = tempfile.mkstemp(prefix=".reloc-probe.", suffix=".tmp", dir=existing)
    except OSError as exc:
        raise write_error(exc, target) from exc
    os.close(fd)
    Path(name).unlink(missing_ok=True)


def same_file(a: Path, b: Path) -> bool:
    """Whether two paths name one file (after resolving links; False when either is absent)."""
    try:
        return Path(a).exists() and Path(b).exists() and Path(a).samefile(b)
    except OSError:
        return False


def is_within(path: Path, folder: Path) -> bool:
    """Whether ``path`` lies inside ``folder`` (both resolved)."""
    try:
        Path(path).resolve().relative_to(Path(folder).resolve())
    except ValueError:
        return False
    return True


def refuse_inputs(out: Path, option: str, inputs: Iterable[tuple[str, Path | None]]) -> None:
    """Refuse ``out`` when it is one of the command's ``inputs`` ((role, path) pairs),
    ``--overwrite`` or not: an output never replaces what the same command reads.
    The one line names both: the option with its path, and the input's role (with
    its own spelling of the path where that differs)."""
    for role, path in inputs:
        if path is not None and same_file(out, path):
            spelled = "" if str(path) == str(out) else f" {path}"
            raise OutputError(
                f"{option} {out} is the {role}{spelled} this command reads; choose another file"
            )


def refuse_input_folders(
    out: Path,
    option: str,
    input_folders: Iterable[tuple[str, Path | None]],
    own: Callable[[Path], bool] | None = None,
) -> None:
    """Refuse an existing ``out`` inside one of ``input_folders`` ((role, folder) whose
    files are all inputs: a dataset), ``--overwrite`` or not, unless ``own`` says it is
    a file of the command's own output type."""
    out = Path(out)
    if not out.exists():
        return
    for role, folder in input_folders:
        if folder is not None and is_within(out, folder) and not (own and own(out)):
            raise OutputError(
                f"{option} {out} is a file of the {role} ({describe(out)}); "
                "choose a file that is not part of it"
            )


def check_output_file(
    out: Path,
    option: str,
    *,
    inputs: Iterable[tuple[str, Path]] = (),
    input_folders: Iterable[tuple[str, Path]] = (),
    own: Callable[[Path], bool] | None = None,
    own_name: str = "",
    overwrite: bool = False,
) -> None:
    """Refuse an output file path before any work (see the module docstring).

    out: the file to write; option: how the user gave it (``--out``).
    inputs: (role, path) of the command's input files; ``out`` may be none of them.
    input_folders: (role, folder) whose existing files are all inputs (a dataset).
    own: tells a file of the command's own output type (replaced without asking).
    own_name: that type in words, for the message ("reloc scene file").
    overwrite: the user allowed replacing an existing file of another type.
    """
    out = Path(out)
    if out.is_dir():
        raise OutputError(f"{option} {out} is a folder; give a file name")
    refuse_inputs(out, option, inputs)
    refuse_input_folders(out, option, input_folders, own)
    if out.exists() and own is not None and not own(out) and not overwrite:
        raise OutputError(
            f"{option} {out} exists and is not a {own_name} ({describe(out)}); "
            "pass --overwrite to replace it, or choose another file"
        )
    probe_folder(out.parent, out)


def check_output_folder(folder: Path, option: str) -> None:
    """A folder a command will fill: not a file, and writable (or creatable) now."""
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise OutputError(f"{option} {folder} is a file, expected a folder")
    probe_folder(folder, folder)


def free_bytes(folder: Path) -> int | None:
    """Free bytes on the file system of ``folder`` (or its nearest existing parent);
    None where the OS cannot say."""
    try:
        return int(shutil.disk_usage(_nearest_existing(Path(folder))).free)
    except OSError:
        return None


def megabytes(n: float) -> str:
    return f"{n / 1e6:,.0f} MB" if n >= 1e6 else f"{n / 1e6:.1f} MB"


def check_free_space(folder: Path, needed: int, what: str, hint: str) -> None:
    """OutputError "no space left on FOLDER ..." when less than ``needed`` bytes are free
    there: for writers that cannot report a full disk themselves (COLMAP's database
    aborts the process)."""
    free = free_bytes(folder)
    if free is not None and free < needed:
        raise OutputError(
            f"no space left on {folder} for {what}: it needs about {megabytes(needed)}, "
            f"{megabytes(free)} free; {hint}"
        )

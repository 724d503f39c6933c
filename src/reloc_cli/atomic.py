"""Atomic file writes: a reader sees either the old file or the complete new one.

Every OSError while writing (no permission, no space left, a read-only file
system, a folder that is a file) becomes one ``OutputError`` naming the target;
the old target is left as it was and the temporary file is removed. The new
file gets the mode of the one it replaces (a new one: 0666 less the umask).
"""

from __future__ import annotations

import contextlib
import errno
import glob
import os
import stat
import tempfile
from collections.abc import Iterator
from pathlib import Path

from reloc_cli.errors import OutputError

_NO_SPACE = {errno.ENOSPC, getattr(errno, "EDQUOT", errno.ENOSPC)}


def _file_in_the_way(path: Path) -> Path | None:
    """The first ancestor of ``path`` that exists and is not a folder, if any."""
    for parent in [*reversed(path.parents), path]:
        if parent.exists() and not parent.is_dir():
            return parent
        if not parent.exists():
            return None
    return None


def write_error(exc: OSError, target: str | Path) -> OutputError:
    """One line for an OSError met while writing ``target``.

    ENOSPC reads "no space left writing TARGET"; the others name the target and
    what the OS said (permission denied, read-only file system, ...).
    """
    target = Path(target)
    if exc.errno in _NO_SPACE:
        return OutputError(f"no space left writing {target}")
    blocker = _file_in_the_way(target.parent)
    if blocker is not None:
        return OutputError(f"cannot write {target}: {blocker} is a file, not a folder")
    reason = (exc.strerror or str(exc) or type(exc).__name__).lower()
    return OutputError(f"cannot write {target}: {reason}")


def stale_temporaries(target: str | Path) -> list[Path]:
    """Temporary files ``atomic_path`` left beside ``target`` (a killed process leaves them)."""
    target = Path(target)
    if not target.parent.is_dir():
        return []
    pattern = f".{glob.escape(target.name)}.*.tmp"
    return sorted(p for p in target.parent.glob(pattern) if p.is_file())


def remove_stale_temporaries(target: str | Path) -> list[Path]:
    """Remove the temporaries of ``target`` left by an interrupted write; returns them."""
    removed = []
    for tmp in stale_temporaries(target):
        with contextlib.suppress(OSError):
            tmp.unlink()
            removed.append(tmp)
    return removed


def _umask() -> int:
    """The process umask, read without changing it where Linux shows it (/proc)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def _final_mode(target: Path) -> int:
    """The mode the new file gets: the replaced file's, else what ``open`` would give
    (0666 less the umask); mkstemp's own 0600 would hide outputs from the group."""
    try:
        return stat.S_IMODE(target.stat().st_mode)
    except OSError:
        return 0o666 & ~_umask()


def folder_mode(target: str | Path) -> int:
    """The mode a folder built under a temporary name (``tempfile.mkdtemp``: 0700) gets
    before it is renamed to ``target``: the replaced folder's, else what ``mkdir``
    would give (0777 less the umask)."""
    try:
        return stat.S_IMODE(Path(target).stat().st_mode)
    except OSError:
        return 0o777 & ~_umask()


def _fsync(path: Path) -> None:
    """Flush a finished temporary to disk, so that errors the OS defers surface before
    the rename (and the rename never replaces a good file with an empty one)."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


@contextlib.contextmanager
def atomic_path(target: str | Path) -> Iterator[Path]:
    """Yield a temporary path beside ``target``; rename it over ``target`` on success.

    On an exception the temporary file is removed and ``target`` is untouched; an
    OSError (from the body, the flush or the rename) becomes an ``OutputError``
    naming ``target``. The temporary file lives in the same folder so that the
    rename is atomic.
    """
    target = Path(target)
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp_name = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
        os.close(fd)
    except OSError as exc:
        raise write_error(exc, target) from exc
    tmp = Path(tmp_name)
    try:
        yield tmp
        _fsync(tmp)
        with contextlib.suppress(OSError):  # e.g. a file system without modes
            tmp.chmod(_final_mode(target))
        tmp.replace(target)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise write_error(exc, target) from exc
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_text_atomic(target: str | Path, text: str) -> None:
    with atomic_path(target) as tmp:
        tmp.write_text(text, encoding="utf-8")

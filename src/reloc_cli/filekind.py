"""What a file is, from its first bytes: for errors that say what an input is *not*.

``read_text_input`` reads a text input (a pose file, a list) and, when it is
binary or not UTF-8, raises one InputError that says so and, where it can
tell, what the file is instead ("not a pose file: an HDF5 file (a scene file?
pass it with --scene)").

A reloc scene file is told from other HDF5 files by its root attribute
``SCENE_MAGIC_ATTR`` = ``SCENE_MAGIC`` (``is_scene_file``); ``scene/schema.py``
takes the two names from here.
"""

from __future__ import annotations

import zipfile
from pathlib import Path

import h5py

from reloc_cli.errors import InputError

SCENE_MAGIC = "reloc-scene"
"""Value of a scene file's root attribute ``magic``: tells our files from any other HDF5 file."""
SCENE_MAGIC_ATTR = "magic"

HDF5_SIGNATURE = b"\x89HDF\r\n\x1a\n"

_SIGNATURES: tuple[tuple[bytes, str], ...] = (
    (HDF5_SIGNATURE, "an HDF5 file"),
    (b"PK\x03\x04", "a zip archive"),
    (b"\x89PNG\r\n\x1a\n", "a PNG image"),
    (b"\xff\xd8\xff", "a JPEG image"),
    (b"\x1f\x8b", "a gzip archive"),
    (b"SQLite format 3\x00", "an SQLite database"),
    (b"%PDF", "a PDF document"),
)
_SNIFF_BYTES = 8192


def binary_kind(head: bytes) -> str | None:
    """'an HDF5 file', 'a zip archive', ..., 'binary data', or None for what may be text."""
    for signature, kind in _SIGNATURES:
        if head.startswith(signature):
            return kind
    if b"\x00" in head[:_SNIFF_BYTES]:
        return "binary data"
    return None


def describe(path: Path) -> str:
    """A few words on what ``path`` holds: 'a reloc scene file', 'a torch checkpoint',
    'an HDF5 file', 'binary data', 'a text file', 'a folder', ..."""
    path = Path(path)
    if path.is_dir():
        return "a folder"
    try:
        with path.open("rb") as fh:
            head = fh.read(_SNIFF_BYTES)
    except OSError as exc:
        return f"unreadable ({(exc.strerror or str(exc)).lower()})"
    kind = binary_kind(head)
    if kind == "an HDF5 file" and is_scene_file(path):
        return "a reloc scene file"
    if kind == "a zip archive" and _is_torch_archive(path):
        return "a torch checkpoint"
    if kind is not None:
        return kind
    if not head:
        return "an empty file"
    return "a text file"


def is_scene_file(path: str | Path) -> bool:
    """Whether ``path`` is an HDF5 file with the reloc scene magic (any schema version)."""
    path = Path(path)
    try:
        if not (path.is_file() and h5py.is_hdf5(path)):
            return False
        with h5py.File(path, "r") as h5:
            magic = h5.attrs.get(SCENE_MAGIC_ATTR)
    except (OSError, RuntimeError, ValueError, TypeError):
        return False
    if isinstance(magic, bytes):
        magic = magic.decode("utf-8", "replace")
    return magic == SCENE_MAGIC


def _is_torch_archive(path: Path) -> bool:
    try:
        with zipfile.ZipFile(path) as archive:
            return any(name.endswith("data.pkl") for name in archive.namelist())
    except (OSError, zipfile.BadZipFile):
        return False


_HINTS = {
    "a reloc scene file": " (pass it with --scene)",
    "an HDF5 file": " (a scene file? pass it with --scene)",
    "a torch checkpoint": " (a checkpoint of `reloc train`? pass it with --model)",
}


def read_text_input(path: Path, what: str) -> str:
    """The UTF-8 text of an input file, or one InputError naming the file.

    what: the kind of file expected, e.g. 'pose file', used as "not a pose file: ...".
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise InputError(
            f"cannot read {what}: {(exc.strerror or str(exc)).lower()}", path
        ) from None
    kind = binary_kind(data[:_SNIFF_BYTES])
    if kind is not None:
        kind = describe(path) if kind in ("an HDF5 file", "a zip archive") else kind
        raise InputError(f"not a {what}: {kind}{_HINTS.get(kind, '')}", path)
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = data[: exc.start].count(b"\n") + 1
        raise InputError(
            f"not a {what}: not UTF-8 text (byte 0x{data[exc.start]:02x})", path, line
        ) from None

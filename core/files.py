"""Writing files so that a reader, a parallel worker or a crash never sees half of one.

Every file graspd writes goes through ``atomic_output``: the data go to a temporary file
beside the target, renamed over it only once complete; on any failure (a full disk, a
read-only folder, an interrupt) the temporary file is removed and the target is untouched.
"""

from __future__ import annotations

import os
import secrets
import zipfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np


@contextmanager
def atomic_output(path: str | os.PathLike) -> Iterator[Path]:
    """A fresh temporary path beside ``path`` (same suffix: np.save and torch.save keep it) for
    the block to write; renamed over ``path`` when the block succeeds, removed when it raises."""
    path = Path(path)
    tmp = path.with_name(f".{path.stem}.{os.getpid()}-{secrets.token_hex(4)}.partial{path.suffix}")
    # Created here rather than by mkstemp, whose 0600 would make every output private to its
    # writer; O_EXCL keeps two writers apart all the same.
    os.close(os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666))
    try:
        yield tmp
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_bytes_atomic(path: str | os.PathLike, data: bytes) -> Path:
    with atomic_output(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def write_text_atomic(path: str | os.PathLike, text: str) -> Path:
    return write_bytes_atomic(path, text.encode())


def describe_write_error(err: OSError, output: str) -> str:
    """One line for a CLI that could not write ``output`` (its flag and path, e.g. "--out x")."""
    return f"{output}: cannot write: {err.strerror or err}"


def cache_dir(env: str, name: str) -> Path:
    """A graspd cache folder: ``$env`` when set, else ``$XDG_CACHE_HOME/graspd/name``, else
    ``~/.cache/graspd/name`` (the XDG base directory convention)."""
    if value := os.environ.get(env):
        return Path(value)
    return Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "graspd" / name


def ensure_writable(path: str | os.PathLike, flag: str, *, directory: bool) -> None:
    """Raise ValueError naming ``flag`` unless ``path`` (a folder, created if missing, or a file's
    folder) takes a file: a read-only or full disk fails before hours of work, not after."""
    folder = Path(path) if directory else Path(path).parent
    # A name of its own: the processes of one distributed run check one --out together.
    probe = folder / f".graspd-write-check-{os.getpid()}-{secrets.token_hex(4)}"
    try:
        folder.mkdir(parents=True, exist_ok=True)
        write_bytes_atomic(probe, b"graspd")
        probe.unlink()
    except OSError as err:
        raise ValueError(describe_write_error(err, f"{flag} {path}")) from None


# Every zip member gets this time stamp: the same arrays make the same bytes, so a sharded
# generation can be checked against an unsharded one file by file.
_ZIP_TIME = (1980, 1, 1, 0, 0, 0)


def save_npz(path: Path, **arrays: np.ndarray) -> None:
    """``np.savez_compressed``'s format, written atomically (a crash never leaves a half file)
    and reproducibly (numpy stamps each member with the current time)."""
    with atomic_output(path) as tmp, zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_DEFLATED) as archive:
        for name, value in arrays.items():
            info = zipfile.ZipInfo(f"{name}.npy", date_time=_ZIP_TIME)
            info.compress_type = zipfile.ZIP_DEFLATED
            with archive.open(info, "w", force_zip64=True) as member:
                np.lib.format.write_array(member, np.asanyarray(value), allow_pickle=False)

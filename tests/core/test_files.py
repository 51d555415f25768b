"""Atomic writes: a failed write leaves the old file and no temporary behind; full and
read-only disks give one line naming the output."""

from __future__ import annotations

import os
import stat

import numpy as np
import pytest

from graspd.core.files import atomic_output, ensure_writable, write_text_atomic


def test_write_replaces_the_file_and_a_failed_write_leaves_it_whole(tmp_path):
    path = tmp_path / "report.json"
    assert write_text_atomic(path, "first") == path and path.read_text() == "first"
    write_text_atomic(path, "second")
    assert path.read_text() == "second"
    with pytest.raises(RuntimeError), atomic_output(path) as tmp:
        tmp.write_text("half of a thi")
        raise RuntimeError("the writer died")
    assert path.read_text() == "second" and sorted(p.name for p in tmp_path.iterdir()) == ["report.json"]


def test_temporary_keeps_the_suffix_and_the_result_the_umask_mode(tmp_path):
    path = tmp_path / "grasps.npy"
    with atomic_output(path) as tmp:
        assert tmp.suffix == ".npy" and tmp.parent == tmp_path
        np.save(tmp, np.arange(3))  # np.save would append .npy to any other name
    np.testing.assert_array_equal(np.load(path), np.arange(3))
    umask = os.umask(0)
    os.umask(umask)
    assert stat.S_IMODE(path.stat().st_mode) == 0o666 & ~umask  # not mkstemp's private 0600


def test_full_and_read_only_disks(small_disks):
    full, read_only = small_disks
    for folder, reason in ((full, "No space left on device"), (read_only, "Read-only file system")):
        target = folder / "out" / "report.json"
        with pytest.raises(ValueError, match=f"^--out {target}: cannot write: {reason}$"):
            ensure_writable(target, "--out", directory=False)
    with pytest.raises(OSError), atomic_output(full / "big.bin") as tmp:
        tmp.write_bytes(b"x" * 1_000_000)
    assert [p.name for p in full.rglob("*") if p.is_file()] == ["filler"]  # no half-written file


def test_write_checks_of_processes_sharing_a_folder_do_not_collide(tmp_path):
    """The ranks of a distributed run check one --out at once: each probe has its own name."""
    from concurrent.futures import ThreadPoolExecutor

    def check(_: int) -> None:
        for _ in range(50):
            ensure_writable(tmp_path, "--out", directory=True)

    with ThreadPoolExecutor(8) as pool:
        list(pool.map(check, range(8)))
    assert list(tmp_path.iterdir()) == []

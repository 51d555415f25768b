"""Atomic text writes: a failed write leaves the old file and no temporary behind."""

from __future__ import annotations

import pytest

from graspd.client.files import write_text_atomic


def test_write_replaces_the_file_and_a_failed_write_leaves_it_whole(tmp_path):
    path = tmp_path / "report.json"
    assert write_text_atomic(path, "first") == path and path.read_text() == "first"
    write_text_atomic(path, "second")
    assert path.read_text() == "second"
    with pytest.raises(TypeError):
        write_text_atomic(path, b"not text")  # type: ignore[arg-type]
    assert path.read_text() == "second" and sorted(p.name for p in tmp_path.iterdir()) == ["report.json"]

"""The process settings every torch CLI applies first (models/process_settings.py)."""

from __future__ import annotations

import sys

import pytest
import torch
from threadpoolctl import threadpool_info

from graspd.models.process_settings import configure_process, retain_freed_memory, single_threaded_numpy_blas


def test_numpy_blas_is_single_threaded_and_torch_keeps_its_threads() -> None:
    torch_threads = torch.get_num_threads()
    assert single_threaded_numpy_blas() >= 1  # numpy's own OpenBLAS
    pools = [p for p in threadpool_info() if p["user_api"] == "blas" and "torch" not in p["filepath"]]
    assert pools and all(p["num_threads"] == 1 for p in pools)
    assert torch.get_num_threads() == torch_threads


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="mallopt is glibc's")
def test_glibc_takes_the_malloc_settings() -> None:
    assert retain_freed_memory()
    configure_process()  # idempotent: the CLIs may each call it
    assert torch.ones(1 << 20).sum() == 1 << 20

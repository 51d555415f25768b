"""The compiled kernel-map sum (models/native_conv.py): built where a compiler is, the same sums
as the torch ops, the same bits run after run, a cached library loaded only where it is the
file its build wrote, and a clean fallback where it cannot be had."""

from __future__ import annotations

import copy
import json
import logging
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from graspd.models import native_conv
from graspd.models.sparse_conv import MapCache, SparseConv3d, SparseTensor, sparse_quantize

from .dense_reference import assert_within_rounding

HAS_COMPILER = bool(shutil.which("c++") or shutil.which("g++"))


@pytest.fixture
def fresh_build(monkeypatch, tmp_path):
    """A cache of its own and no library loaded yet; the process's library is back afterwards."""
    cache = tmp_path / "kernels"
    monkeypatch.setenv(native_conv.CACHE_ENV, str(cache))
    native_conv._library.cache_clear()
    yield cache
    native_conv._library.cache_clear()


def surface_tensor(channels: int) -> SparseTensor:
    """A few thousand sites on two bent surfaces, as a depth frame's voxels lie."""
    gen = torch.Generator().manual_seed(5)
    u, v = torch.rand(2, 6000, generator=gen) * 0.3
    clouds = [torch.stack([u, v, 0.05 * torch.sin(20 * u) + 0.02 * v], 1),
              torch.stack([u, 0.02 * torch.cos(15 * v), v], 1)]
    coords, _ = sparse_quantize(clouds, 0.005)
    return SparseTensor(coords, torch.randn(len(coords), channels, generator=gen))


def test_builds_where_a_compiler_is() -> None:
    if not HAS_COMPILER:
        pytest.skip("no C++ compiler on this machine: the torch ops serve")
    assert native_conv.available()


@pytest.mark.skipif(not native_conv.available(), reason="the native kernel did not build here")
def test_same_sums_as_the_torch_ops_and_deterministic(monkeypatch) -> None:
    """Three layers, forward and backward: the same bits twice, and within the rounding bound of
    the torch ops' sums. The chain's is the sum of its sums' term counts (to first order an
    error passes on through the layers after it, scaled as the magnitudes are)."""
    torch.manual_seed(0)
    x = surface_tensor(32)
    layers = [SparseConv3d(32, 48, 3), SparseConv3d(48, 64, 3, stride=2), SparseConv3d(64, 40, 2, stride=2,
                                                                                        transposed=True)]
    grad = torch.randn(len(x.coords), 40)

    def run(layers: list[SparseConv3d], feats: torch.Tensor, grad: torch.Tensor) -> list[torch.Tensor]:
        feats = feats.clone().requires_grad_(True)
        a = layers[0](x.with_feats(feats))
        out = layers[2](layers[1](a), target=a).feats
        (out * grad).sum().backward()
        grads = [layer.weight.grad.clone() for layer in layers]
        for layer in layers:
            layer.weight.grad = None
        return [out.detach(), feats.grad, *grads]

    one, two = run(layers, x.feats, grad), run(layers, x.feats, grad)
    assert all(torch.equal(a, b) for a, b in zip(one, two, strict=True))
    magnitude_layers = copy.deepcopy(layers)
    for layer in magnitude_layers:
        layer.weight.data.abs_()
    magnitude = run(magnitude_layers, x.feats.abs(), grad.abs())
    monkeypatch.setattr(native_conv, "applies", lambda *_: False)
    reference = run(layers, x.feats, grad)
    terms = sum((conv.in_channels + conv.out_channels) * conv.kernel_size**3 for conv in layers)
    terms += len(x.coords)  # the most pairs an offset of a weight gradient sums
    names = ["output", "input gradient", *(f"layer {i} weight gradient" for i in (1, 2, 3))]
    for name, got, expected, size in zip(names, one, reference, magnitude, strict=True):
        assert_within_rounding(got, expected, size, torch.full_like(size, terms), name)


@pytest.mark.skipif(not native_conv.available(), reason="the native kernel did not build here")
def test_kernel_maps_equal_the_torch_ops(monkeypatch) -> None:
    """The native queries list the same pairs in the same order, and the same occupancy."""
    coords = surface_tensor(1).coords
    coords = coords[torch.randperm(len(coords), generator=torch.Generator().manual_seed(0))]  # any order

    def maps() -> list:
        cache = MapCache()
        coarse = cache.coarse_coords(coords, 1)
        return [cache.submanifold_map(coords, 3, 1), cache.submanifold_map(coarse, 5, 2),
                cache.downsample_map(coords, 3, 1), cache.downsample_map(coords, 2, 1),
                cache.upsample_map(coarse, coords, 2, 2), cache.upsample_map(coarse, coords, 3, 2),
                cache.occupancy(coords, 5, 1)]

    native = maps()
    monkeypatch.setattr(native_conv, "builds_maps", lambda *_: False)
    for a, b in zip(native, maps(), strict=True):
        if isinstance(a, torch.Tensor):
            assert a.dtype == b.dtype and torch.equal(a, b)
        else:
            for field in ("offsets", "counts", "num_out", "identity"):
                assert getattr(a, field) == getattr(b, field)
            assert torch.equal(a.in_idx, b.in_idx) and torch.equal(a.out_idx, b.out_idx)


def test_wide_layers_with_many_pairs_keep_the_torch_ops() -> None:
    feats = torch.zeros(10, 192)
    wide, narrow = torch.zeros(27, 192, 192), torch.zeros(27, 192, 48)
    assert native_conv.applies(feats, wide, 200) == native_conv.available()  # few pairs an offset
    assert not native_conv.applies(feats, wide, 600)
    assert native_conv.applies(feats, narrow, 5000) == native_conv.available()
    assert not native_conv.applies(feats.double(), narrow.double(), 100)
    assert not native_conv.applies(feats, torch.zeros(27, 192, 12), 100)  # Cout not a multiple of 8


def test_switched_off_by_the_environment(monkeypatch, fresh_build) -> None:
    monkeypatch.setenv(native_conv.DISABLE_ENV, "0")
    assert not native_conv.available()
    assert not fresh_build.exists()


@pytest.mark.parametrize("failure", ["no compiler", "unknown target"])
def test_a_failed_build_falls_back_with_a_warning(failure, monkeypatch, fresh_build, caplog) -> None:
    if failure == "no compiler":
        monkeypatch.setenv("CXX", "false")  # exits 1 to everything
        reasons = ["returned non-zero exit status 1"]
    elif not HAS_COMPILER:
        pytest.skip("no C++ compiler")
    else:  # the compiler's error and its notes, many lines: the warning quotes the error line
        monkeypatch.setattr(native_conv, "available", lambda: native_conv._library("no-such-cpu") is not None)
        reasons = ["error", "no-such-cpu"]
    with caplog.at_level(logging.WARNING, logger=native_conv.__name__):
        assert not native_conv.available()
    (warning,) = one_line_warnings(caplog)
    assert warning.startswith("the sparse conv's native kernel is not used, torch ops run instead: ")
    assert all(reason in warning for reason in reasons), warning
    x = surface_tensor(8)
    conv = SparseConv3d(8, 16, 3)
    assert not native_conv.applies(x.feats, conv.weight, 100)
    out = conv(x).feats  # the torch ops
    assert out.shape == (len(x.coords), 16) and torch.isfinite(out).all()


@pytest.mark.skipif(not HAS_COMPILER, reason="no C++ compiler")
def test_a_cache_others_may_write_is_not_loaded(fresh_build, caplog) -> None:
    fresh_build.mkdir()
    fresh_build.chmod(0o777)  # e.g. GRASPD_KERNEL_CACHE pointed at a shared folder
    with caplog.at_level(logging.WARNING, logger=native_conv.__name__):
        assert not native_conv.available()
    assert "writable by other users" in caplog.text and not list(fresh_build.iterdir())


def one_line_warnings(caplog) -> list[str]:
    """The native_conv warnings logged, each checked to be one line."""
    messages = [record.getMessage() for record in caplog.records
                if record.name == native_conv.__name__ and record.levelno >= logging.WARNING]
    assert all("\n" not in message for message in messages), messages
    return messages


def cached_library(cache: Path) -> Path:
    (library,) = cache.glob("*.so")
    return library


def available_in_a_new_process(cache: Path) -> subprocess.CompletedProcess:
    """``available()`` in a new process with this cache: builds there leave this process
    without the library mapped (damaging a mapped library crashes its process, and a path
    once loaded is loaded again from memory)."""
    script = ("import logging; logging.basicConfig(); from graspd.models import native_conv; "
              "print(native_conv.available())")
    env = {**os.environ, native_conv.CACHE_ENV: str(cache)}
    return subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True,
                          timeout=300)


def build_unloaded(cache: Path) -> Path:
    assert available_in_a_new_process(cache).stdout.split() == ["True"]
    return cached_library(cache)


def matches_its_record(library: Path) -> bool:
    recorded = json.loads(native_conv._record_of(library).read_text())
    return recorded == native_conv._fingerprint(library.read_bytes())


@pytest.mark.skipif(not HAS_COMPILER, reason="no C++ compiler")
def test_built_once_into_the_cache(fresh_build) -> None:
    assert native_conv.available()
    assert fresh_build.stat().st_mode & 0o777 == 0o700
    built = cached_library(fresh_build)
    assert sorted(fresh_build.iterdir()) == [native_conv._record_of(built), built]
    assert matches_its_record(built)
    stamp = built.stat().st_mtime_ns
    native_conv._library.cache_clear()
    assert native_conv.available()
    assert built.stat().st_mtime_ns == stamp and len(list(fresh_build.iterdir())) == 2


@pytest.mark.skipif(not HAS_COMPILER, reason="no C++ compiler")
def test_a_truncated_cached_library_is_rebuilt_not_loaded(fresh_build) -> None:
    """Half a library (a full disk, a copy cut short) kills the process that maps it with SIGBUS:
    a fresh process given one warns, builds it again and runs the native kernel."""
    library = build_unloaded(fresh_build)
    size = library.stat().st_size
    library.write_bytes(library.read_bytes()[:4096])
    run = available_in_a_new_process(fresh_build)
    assert run.returncode == 0, f"exit {run.returncode}: {run.stderr}"
    assert run.stdout.split() == ["True"]
    (warning,) = [line for line in run.stderr.splitlines() if line.startswith("WARNING")]
    assert f"{library} is not loaded, 4096 bytes where its build wrote {size}: building it again" in warning
    assert library.stat().st_size == size and matches_its_record(library)


@pytest.mark.skipif(not HAS_COMPILER, reason="no C++ compiler")
@pytest.mark.parametrize("damage", ["altered", "unrecorded"])
def test_a_cached_library_unlike_its_record_is_rebuilt(damage, fresh_build, caplog) -> None:
    library = build_unloaded(fresh_build)
    if damage == "altered":  # same size, one byte of the code changed
        data = bytearray(library.read_bytes())
        data[len(data) // 2] ^= 0xFF
        library.write_bytes(bytes(data))
        reason = "its SHA-256 differs from the one recorded at its build"
    else:  # built by a graspd that kept no records
        native_conv._record_of(library).unlink()
        reason = "no size and SHA-256 recorded at its build"
    with caplog.at_level(logging.WARNING, logger=native_conv.__name__):
        assert native_conv.available()
    (warning,) = one_line_warnings(caplog)
    assert warning.startswith(f"{library} is not loaded, {reason}") and matches_its_record(library)
    assert f"{library} (deleted)" not in Path("/proc/self/maps").read_text()  # the old file never mapped


@pytest.mark.skipif(not HAS_COMPILER, reason="no C++ compiler")
def test_a_library_without_the_functions_falls_back_with_a_warning(monkeypatch, fresh_build, tmp_path,
                                                                    caplog) -> None:
    """A compiler that builds something else (here: a library of one unrelated function)."""
    compiler = tmp_path / "other-c++"
    compiler.write_text("#!/bin/sh\n"
                        "if [ \"$1\" = --version ]; then exec c++ --version; fi\n"
                        "while [ $# -gt 1 ]; do [ \"$1\" = -o ] && out=$2; shift; done\n"
                        "echo 'extern \"C\" int unrelated() { return 0; }' |\n"
                        "  exec c++ -shared -fPIC -x c++ - -o \"$out\"\n")
    compiler.chmod(0o755)
    monkeypatch.setenv("CXX", str(compiler))
    with caplog.at_level(logging.WARNING, logger=native_conv.__name__):
        assert not native_conv.available()
    (warning,) = one_line_warnings(caplog)
    library = cached_library(fresh_build)
    assert warning == (f"the sparse conv's native kernel is not used, torch ops run instead: {library}: "
                       "undefined symbol: graspd_kernel_map_conv")
    x = surface_tensor(8)
    conv = SparseConv3d(8, 16, 3)
    assert not native_conv.applies(x.feats, conv.weight, 100)
    assert torch.isfinite(conv(x).feats).all()  # the torch ops

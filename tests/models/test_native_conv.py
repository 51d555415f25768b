"""The compiled kernel-map sum (models/native_conv.py): built where a compiler is, the same sums
as the torch ops, the same bits run after run, and a clean fallback where it cannot build."""

from __future__ import annotations

import copy
import logging
import shutil

import pytest
import torch

from graspd.models import native_conv
from graspd.models.sparse_conv import MapCache, SparseConv3d, SparseTensor, sparse_quantize

from .dense_reference import assert_within_rounding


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
    if not (shutil.which("c++") or shutil.which("g++")):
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


def test_a_failed_build_falls_back_with_a_warning(monkeypatch, fresh_build, caplog) -> None:
    monkeypatch.setenv("CXX", "false")  # exits 1 to everything
    with caplog.at_level(logging.WARNING, logger=native_conv.__name__):
        assert not native_conv.available()
    assert "is not used" in caplog.text
    x = surface_tensor(8)
    conv = SparseConv3d(8, 16, 3)
    assert not native_conv.applies(x.feats, conv.weight, 100)
    out = conv(x).feats  # the torch ops
    assert out.shape == (len(x.coords), 16) and torch.isfinite(out).all()


@pytest.mark.skipif(not (shutil.which("c++") or shutil.which("g++")), reason="no C++ compiler")
def test_a_cache_others_may_write_is_not_loaded(fresh_build, caplog) -> None:
    fresh_build.mkdir()
    fresh_build.chmod(0o777)  # e.g. GRASPD_KERNEL_CACHE pointed at a shared folder
    with caplog.at_level(logging.WARNING, logger=native_conv.__name__):
        assert not native_conv.available()
    assert "writable by other users" in caplog.text and not list(fresh_build.iterdir())


@pytest.mark.skipif(not (shutil.which("c++") or shutil.which("g++")), reason="no C++ compiler")
def test_built_once_into_the_cache(fresh_build) -> None:
    assert native_conv.available()
    assert fresh_build.stat().st_mode & 0o777 == 0o700
    (built,) = fresh_build.iterdir()
    stamp = built.stat().st_mtime_ns
    native_conv._library.cache_clear()
    assert native_conv.available()
    assert list(fresh_build.iterdir()) == [built] and built.stat().st_mtime_ns == stamp

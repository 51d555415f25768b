"""Sparse conv against dense torch conv3d / conv_transpose3d, forward and gradients, each
element within its rounding bound (tests/models/dense_reference.py): the torch ops in float64,
the native kernel (models/native_conv.py) in float32, built afresh for this CPU and for a
baseline target of its architecture, so that the bound holds for the sums of either.
"""

from __future__ import annotations

import platform

import pytest
import torch
from torch.nn import functional

from graspd.models import native_conv, sparse_conv
from graspd.models.sparse_conv import (
    COORD_LIMIT,
    MapCache,
    SparseBatchNorm,
    SparseConv3d,
    SparseReLU,
    SparseTensor,
    devoxelize,
    kernel_offsets,
    pack_keys,
    sparse_cat,
    sparse_quantize,
    unpack_keys,
    voxel_mean,
)

from .dense_reference import random_coords, run_both

# grid size, sites per batch, Cin, Cout; the full 4^3 block puts a site in every cell (every
# kernel offset of an inner site is taken).
SIZES = [(8, 60, 3, 4), (12, 400, 5, 6), (4, 64, 2, 3)]
# The native kernel takes Cout in multiples of 8 (1, 2 and 3 vectors of columns a block, and
# 24 + 16 + 8); its input gradient takes Cin in multiples of 8 (Cin 5: the torch ops' instead).
NATIVE_SIZES = [(8, 60, 8, 16), (12, 400, 16, 56), (4, 64, 5, 8), (12, 300, 24, 40)]
# Build targets of the native kernel: the CPU here, as the server builds it, and the oldest
# CPUs of the architecture (x86-64-v2: SSE4.2, no AVX, no FMA), whose sums round otherwise.
TARGETS = {"native": native_conv.NATIVE, "baseline": {"x86_64": "x86-64-v2", "aarch64": "armv8-a"}.get(
    platform.machine())}
# The baseline's two sizes take every block width of columns (3 + 3 + 1 and 3 + 2 vectors).
CASES = ([("torch", *s) for s in SIZES] + [("native", *s) for s in NATIVE_SIZES]
         + [("baseline", *s) for s in NATIVE_SIZES if s[0] == 12])


@pytest.fixture(scope="session")
def kernel_builds(tmp_path_factory) -> dict:
    """The native kernel built for each of TARGETS into a cache of its own (None where it does
    not build), beside the process's own library."""
    builds = {}
    with pytest.MonkeyPatch.context() as env:
        for path, march in TARGETS.items():
            env.setenv(native_conv.CACHE_ENV, str(tmp_path_factory.mktemp(f"kernels-{path}")))
            builds[path] = march and native_conv._library.__wrapped__(march)
    return builds


@pytest.fixture
def native_calls(request, monkeypatch) -> list[int]:
    """The conv path of a case: "torch" runs float64 (which the native kernel never takes),
    "native" and "baseline" float32 through the kernel built for that target, whose calls are
    counted."""
    path = request.node.callspec.params["path"]
    calls: list[int] = []
    if path != "torch":
        library = request.getfixturevalue("kernel_builds")[path]
        if library is None:
            pytest.skip(f"the native sparse conv kernel did not build for -march={TARGETS[path]} here "
                        "(no C++ compiler, or one that does not know the target?)")
        monkeypatch.setattr(native_conv, "_library", lambda *_: library)
        real = native_conv.kernel_map_conv_
        monkeypatch.setattr(native_conv, "kernel_map_conv_", lambda *a: calls.append(1) or real(*a))
    return calls


def case_dtype(path: str) -> torch.dtype:
    return torch.float64 if path == "torch" else torch.float32


@pytest.fixture(params=["dense-table", "sorted-search"])
def lookup(request, monkeypatch) -> str:
    """Both ways of finding kernel-map pairs: the dense table these small grids get, and the
    binary search that large boxes fall back to."""
    if request.param == "sorted-search":
        monkeypatch.setattr(sparse_conv, "DENSE_CELLS_PER_SITE", 0)
    return request.param


@pytest.mark.parametrize("path,size,per_batch,cin,cout", CASES)
@pytest.mark.parametrize("kernel", [1, 3, 5])
@pytest.mark.parametrize("stride", [1, 4])
def test_submanifold_matches_dense(path, size, per_batch, cin, cout, kernel, stride, lookup,
                                   native_calls) -> None:
    dtype = case_dtype(path)
    gen = torch.Generator().manual_seed(size * kernel + stride)
    coords = random_coords(gen, size, per_batch, stride)
    x = SparseTensor(coords, torch.randn(len(coords), cin, generator=gen, dtype=dtype), stride)
    conv = SparseConv3d(cin, cout, kernel, bias=True).to(dtype)
    torch.nn.init.normal_(conv.bias)
    out = run_both(conv, x, size)
    assert out.coords is x.coords and out.tensor_stride == stride
    assert bool(native_calls) == (path != "torch" and kernel > 1)


@pytest.mark.parametrize("path,size,per_batch,cin,cout", CASES)
@pytest.mark.parametrize("kernel", [2, 3])
@pytest.mark.parametrize("stride", [1, 2])
def test_downsample_matches_dense(path, size, per_batch, cin, cout, kernel, stride, lookup,
                                  native_calls) -> None:
    dtype = case_dtype(path)
    gen = torch.Generator().manual_seed(size * kernel + stride)
    coords = random_coords(gen, size, per_batch, stride)
    x = SparseTensor(coords, torch.randn(len(coords), cin, generator=gen, dtype=dtype), stride)
    conv = SparseConv3d(cin, cout, kernel, stride=2).to(dtype)
    out = run_both(conv, x, size)
    step = 2 * stride
    expected = torch.unique(torch.cat([coords[:, :1], torch.div(coords[:, 1:], step, rounding_mode="floor")
                                       * step], dim=1), dim=0)
    assert out.tensor_stride == step
    assert torch.equal(torch.unique(out.coords, dim=0), expected) and len(out.coords) == len(expected)
    assert bool(native_calls) == (path != "torch")


@pytest.mark.parametrize("path,size,per_batch,cin,cout", CASES)
@pytest.mark.parametrize("kernel", [2, 3])
@pytest.mark.parametrize("fine_stride", [1, 4])
def test_transposed_matches_dense(path, size, per_batch, cin, cout, kernel, fine_stride, lookup,
                                  native_calls) -> None:
    """Upsampling from the downsampled sites of ``target`` back onto ``target`` (a UNet decoder)."""
    dtype = case_dtype(path)
    gen = torch.Generator().manual_seed(size * kernel + fine_stride)
    target = random_coords(gen, 2 * size, per_batch, fine_stride)
    coarse = MapCache().coarse_coords(target, fine_stride)
    coarse = coarse[torch.randperm(len(coarse), generator=gen)]
    x = SparseTensor(coarse, torch.randn(len(coarse), cin, generator=gen, dtype=dtype), 2 * fine_stride)
    conv = SparseConv3d(cin, cout, kernel, stride=2, transposed=True).to(dtype)
    out = run_both(conv, x, size, target=target)
    assert out.coords is target and out.tensor_stride == fine_stride
    assert bool(native_calls) == (path != "torch")


@pytest.mark.parametrize("path", list(TARGETS))
def test_a_layer_of_the_network_size_keeps_the_bound(path, native_calls) -> None:
    """32 -> 64 channels (a stage of the shipped erf-cpu backbone) on 3000 sites: a weight
    gradient sums 3000 products, more rounding than a fixed tolerance fit for the small cases
    (2e-5) allows; the bound grows with the terms."""
    gen = torch.Generator().manual_seed(7)
    coords = random_coords(gen, 16, 1500)
    x = SparseTensor(coords, torch.randn(len(coords), 32, generator=gen))
    conv = SparseConv3d(32, 64, 3, bias=True)
    torch.nn.init.normal_(conv.bias)
    run_both(conv, x, 16)
    assert native_calls


def test_transposed_target_as_sparse_tensor() -> None:
    gen = torch.Generator().manual_seed(0)
    fine = SparseTensor(random_coords(gen, 8, 50), torch.randn(100, 2, generator=gen))
    down = SparseConv3d(2, 3, 2, stride=2)
    up = SparseConv3d(3, 2, 2, stride=2, transposed=True)
    coarse = down(fine)
    by_tensor, by_coords = up(coarse, target=fine), up(coarse, target=fine.coords)
    assert by_tensor.coords is fine.coords and torch.equal(by_tensor.feats, by_coords.feats)
    with pytest.raises(ValueError, match="tensor_stride 1"):
        up(coarse, target=coarse)
    with pytest.raises(ValueError, match="target sites"):
        up(coarse)


@pytest.mark.parametrize("native", [True, False])
def test_queries_outside_a_table_fall_back_to_the_search(native, monkeypatch) -> None:
    """One dense table per (sites, stride) serves every map; a map whose queries leave its
    box (coarse sites far from the targets of a transposed conv) takes the binary search,
    with the same pairs as where every map does."""
    if native and not native_conv.available():
        pytest.skip("the native sparse conv kernel did not build here (no C++ compiler?)")
    if not native:
        monkeypatch.setattr(native_conv, "builds_maps", lambda *_: False)
    gen = torch.Generator().manual_seed(5)
    fine = random_coords(gen, 8, 60)
    near = MapCache().coarse_coords(fine, 1)
    far = near + torch.tensor([0, 64, 0, 0])
    searches: list[int] = []
    real_search = MapCache._search
    monkeypatch.setattr(MapCache, "_search", lambda *a: searches.append(1) or real_search(*a))

    def maps(coarse: torch.Tensor) -> tuple:
        kmap = MapCache().upsample_map(coarse, fine, 2, 2)
        return kmap.in_idx, kmap.out_idx, kmap.offsets, kmap.counts

    for coarse in (near, torch.cat([near, far]), far):
        searches.clear()
        got = maps(coarse)
        assert bool(searches) == (coarse is not near)
        with monkeypatch.context() as search_only:
            search_only.setattr(sparse_conv, "DENSE_CELLS_PER_SITE", 0)
            expected = maps(coarse)
        assert all(torch.equal(a, b) for a, b in zip(got[:2], expected[:2], strict=True))
        assert got[2:] == expected[2:]
    assert len(maps(far)[0]) == 0


def test_deterministic_and_cache_reuse() -> None:
    gen = torch.Generator().manual_seed(3)
    coords = random_coords(gen, 16, 800)
    feats = torch.randn(len(coords), 8, generator=gen)
    net = torch.nn.ModuleList([SparseConv3d(8, 8, 3), SparseConv3d(8, 8, 2, stride=2),
                               SparseConv3d(8, 8, 3), SparseConv3d(8, 8, 2, stride=2, transposed=True)])

    def run(x: SparseTensor) -> torch.Tensor:
        a = net[0](x)
        b = net[2](net[1](a))
        return net[3](b, target=a).feats

    first = run(SparseTensor(coords, feats))
    second = run(SparseTensor(coords.clone(), feats.clone()))  # fresh coordinates, fresh cache
    assert torch.equal(first, second)
    x = SparseTensor(coords, feats)
    cached_once = run(x)
    entries = len(x.maps)
    assert torch.equal(run(x), cached_once) and torch.equal(cached_once, first)
    assert len(x.maps) == entries  # the second pass built nothing


def test_keys_round_trip_and_order() -> None:
    gen = torch.Generator().manual_seed(4)
    xyz = torch.randint(-COORD_LIMIT, COORD_LIMIT, (500, 3), generator=gen)
    coords = torch.cat([torch.randint(0, 5, (500, 1), generator=gen), xyz], dim=1)
    keys = pack_keys(coords)
    assert torch.equal(unpack_keys(keys), coords)
    lexicographic = sorted(range(500), key=lambda i: tuple(coords[i].tolist()))
    assert torch.equal(torch.argsort(keys), torch.tensor(lexicographic))


def test_kernel_offsets_convention() -> None:
    assert kernel_offsets(3)[0].tolist() == [-1, -1, -1] and kernel_offsets(3)[13].tolist() == [0, 0, 0]
    assert kernel_offsets(3)[1].tolist() == [-1, -1, 0]  # z is the fastest index, as in conv3d's w[..., z]
    assert kernel_offsets(2).tolist()[:2] == [[0, 0, 0], [0, 0, 1]] and len(kernel_offsets(5)) == 125


def test_entry_point_validation() -> None:
    feats = torch.ones(2, 1)
    with pytest.raises(ValueError, match="duplicate"):
        SparseTensor(torch.tensor([[0, 1, 2, 3], [0, 1, 2, 3]]), feats)
    with pytest.raises(ValueError, match=r"x, y, z must be in .*got \[1, 16384\]"):
        SparseTensor(torch.tensor([[0, 3, 3, 3], [0, 1, 2, COORD_LIMIT]]), feats)
    with pytest.raises(ValueError, match="batch indices"):
        SparseTensor(torch.tensor([[-1, 0, 0, 0], [0, 0, 0, 0]]), feats)
    with pytest.raises(ValueError, match="multiples of 2"):
        SparseTensor(torch.tensor([[0, 0, 0, 0], [0, 1, 0, 0]]), feats, tensor_stride=2)
    with pytest.raises(ValueError, match="tensor_stride must be one of"):
        SparseTensor(torch.tensor([[0, 0, 0, 0], [0, 3, 0, 0]]), feats, tensor_stride=3)
    with pytest.raises(ValueError, match="int64"):
        SparseTensor(torch.zeros(2, 4, dtype=torch.int32), feats)
    with pytest.raises(ValueError, match="3 rows"):
        SparseTensor(torch.tensor([[0, 0, 0, 0], [0, 1, 0, 0]]), torch.ones(3, 1))
    with pytest.raises(ValueError, match="odd kernel_size"):
        SparseConv3d(1, 1, 2)
    with pytest.raises(ValueError, match="kernel_size 2 or 3"):
        SparseConv3d(1, 1, 5, stride=2)
    top = SparseTensor(torch.tensor([[0, 0, 0, 0]]), torch.ones(1, 1), tensor_stride=16)
    with pytest.raises(ValueError, match="past tensor_stride 16"):
        SparseConv3d(1, 1, 2, stride=2)(top)


def test_norm_relu_cat() -> None:
    gen = torch.Generator().manual_seed(5)
    coords = random_coords(gen, 6, 30)
    x = SparseTensor(coords, torch.randn(60, 4, generator=gen))
    y = SparseReLU()(SparseBatchNorm(4)(x))
    assert y.coords is coords and bool((y.feats >= 0).all())
    expected = functional.batch_norm(x.feats, None, None, training=True).relu()
    torch.testing.assert_close(y.feats, expected)
    cat = sparse_cat(x, y)
    assert cat.num_channels == 8 and torch.equal(cat.feats[:, 4:], y.feats)
    with pytest.raises(ValueError, match="same sites"):
        sparse_cat(x, SparseTensor(coords.flip(0), x.feats))


def test_sparse_quantize_batches_of_different_sizes() -> None:
    gen = torch.Generator().manual_seed(6)
    clouds = [torch.rand(300, 3, generator=gen) * 0.1 - 0.05, torch.rand(200, 3, generator=gen) * 0.05]
    voxel = 0.005
    coords, inverse = sparse_quantize(clouds, voxel)
    points = torch.cat(clouds)
    batch = torch.cat([torch.zeros(300, dtype=torch.int64), torch.ones(200, dtype=torch.int64)])
    expected = torch.cat([batch[:, None], torch.floor(points.double() / voxel).long()], dim=1)
    assert torch.equal(coords[inverse], expected)
    assert len(torch.unique(coords, dim=0)) == len(coords)
    assert torch.equal(torch.argsort(pack_keys(coords)), torch.arange(len(coords)))  # sorted
    same_size, inv = sparse_quantize(torch.stack([clouds[0], clouds[0]]), voxel)
    assert len(same_size) == 2 * int((coords[:, 0] == 0).sum()) and len(inv) == 600
    x = SparseTensor(coords, voxel_mean(points, inverse, len(coords)))
    back = devoxelize(x, inverse)
    assert back.shape == (500, 3) and bool(((back - points).abs() < voxel).all())
    with pytest.raises(ValueError, match="voxel_size"):
        sparse_quantize(clouds, 0.0)
    with pytest.raises(ValueError, match="limit is"):
        sparse_quantize([torch.tensor([[100.0, 0.0, 0.0]])], voxel)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device")
def test_cuda_matches_cpu() -> None:
    gen = torch.Generator().manual_seed(7)
    coords = random_coords(gen, 24, 3000)
    feats = torch.randn(len(coords), 16, generator=gen, dtype=torch.float64)
    layers = [SparseConv3d(16, 16, 5), SparseConv3d(16, 32, 3, stride=2),
              SparseConv3d(32, 16, 2, stride=2, transposed=True)]
    results = []
    for device in ("cpu", "cuda"):
        nets = [layer.double().to(device) for layer in layers]
        f = feats.to(device).requires_grad_(True)
        x = SparseTensor(coords.to(device), f)
        a = nets[0](x)
        out = nets[2](nets[1](a), target=a)
        out.feats.square().sum().backward()
        results.append((out.feats.cpu(), f.grad.cpu(), [n.weight.grad.cpu() for n in nets]))
        for n in nets:
            n.weight.grad = None
    (o_cpu, g_cpu, w_cpu), (o_gpu, g_gpu, w_gpu) = results
    torch.testing.assert_close(o_gpu, o_cpu)
    torch.testing.assert_close(g_gpu, g_cpu)
    for a, b in zip(w_gpu, w_cpu, strict=True):
        torch.testing.assert_close(a, b)

"""Sparse 3D convolution in plain PyTorch (CPU and CUDA): tensors, layers and voxelisation.

Hand-written because spconv 2.3.8's CPU build gives wrong results with 2 torch threads and
MinkowskiEngine 0.5.4 is unmaintained (docs/CONVENTIONS.md "Measured").

Conventions (MinkowskiEngine's, so that MinkUNet-style networks carry over):
- A ``SparseTensor`` holds ``coords`` (N, 4) int64 ``[batch, x, y, z]`` in units of the base
  voxel and ``feats`` (N, C); at ``tensor_stride`` s every x, y, z is a multiple of s.
- Keys: one int64 per site, batch in bits 48-62 and x, y, z + 2**15 in three 16-bit fields,
  so key order is (batch, x, y, z) order and key(c + d) = key(c) + key_offset(d). The entry
  points accept |x|, |y|, |z| < COORD_LIMIT (2**14 base voxels, 81.9 m at 5 mm) and batch
  in [0, MAX_BATCH); the other 2**14 of each field is headroom for neighbour queries, which
  reach at most 2 * 16 voxels beyond a site.
- Kernel offsets: weight index k = i*K*K + j*K + l holds offset (i, j, l) - c along (x, y, z),
  with c = K // 2 for odd K and c = 0 for even K, in units of the input stride; weight is
  (K**3, Cin, Cout) and ``weight[k]`` equals ``conv3d``'s ``w[:, :, i, j, l].T`` (and
  ``conv_transpose3d``'s ``w[:, :, i, j, l]``).
- Submanifold (stride 1): out[p] = sum_k in[p + d_k * s] @ W[k], output sites = input sites.
- Downsampling (stride 2): output sites = unique(floor(c / 2s) * 2s) per batch and
  out[o] = sum_k in[o + d_k * s] @ W[k]; kernel 2 equals dense conv3d(stride 2, padding 0),
  kernel 3 dense conv3d(stride 2, padding 1) on a grid whose origin is a multiple of 2s.
- Transposed (stride 2): in[o] @ W[k] is added to the target site o + d_k * s / 2, only at the
  given target sites (MinkowskiEngine's generative=False); equals dense conv_transpose3d with
  padding c, read at the targets.

Kernel maps come from a dense table of the sites' bounding box, one per (sites, stride),
padded so that every map of those sites queries inside it (queried on the CPU by the
compiled loops of models/native_conv.py), or, where that box is large or a query leaves it,
from sorted keys and torch.searchsorted; they are built once per (coordinates, kernel,
stride) and kept in the ``MapCache`` that every tensor derived from one input shares.
Compute per map, on the CPU in float32: the compiled kernel, which fuses gather, matmul and
scatter (docs/results/journal "Eighth pass"); elsewhere, or without a compiler: one index_select
of all input rows, one matmul per offset, one index_add_ (index_select, not fancy indexing:
its backward is 5x faster, docs/CONVENTIONS.md).
The gradients take the same paths: in C++ the input gradient is the same fused sum with
the pairs reversed and the weight gradient a fused gather and outer-product sum; in torch
ops one matmul per offset each.
On CPU the result is deterministic; on CUDA index_add_ accumulates with atomics, so float
sums may differ in the last bits between runs.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import torch
from torch import Tensor, nn

from graspd.models import native_conv
from graspd.models.folding import FoldCache

COORD_LIMIT = 1 << 14  # |x|, |y|, |z| < COORD_LIMIT base voxels
MAX_BATCH = 1 << 15  # batch index in [0, MAX_BATCH)
TENSOR_STRIDES = (1, 2, 4, 8, 16)  # 4 stride-2 downsamples (MinkUNet)
_FIELD_BITS = 16
_FIELD_OFFSET = 1 << 15  # x + _FIELD_OFFSET is in [2**14, 3 * 2**14) for valid coordinates
_FIELD_MASK = (1 << _FIELD_BITS) - 1
_BATCH_SHIFT = 3 * _FIELD_BITS
# Kernel maps look sites up in a dense table of their bounding box up to this many cells a
# site (int32: 1 KiB a site), else by binary search in sorted keys.
DENSE_CELLS_PER_SITE = 256
# Steps of padding around a table's sites: every map of the backbone's layers (the kernel-5
# stem; kernel 3 submanifold, kernel 2 and 3 down- and upsampling) queries inside it, so one
# table per (sites, stride) serves them all.
TABLE_MARGIN = 2


# -- keys ------------------------------------------------------------------------------------
def pack_keys(coords: Tensor) -> Tensor:
    """coords: (N, 4) int64 [batch, x, y, z] within the documented limits -> (N,) int64 keys."""
    b, x, y, z = coords.unbind(1)
    return ((b << _BATCH_SHIFT) | ((x + _FIELD_OFFSET) << (2 * _FIELD_BITS))
            | ((y + _FIELD_OFFSET) << _FIELD_BITS) | (z + _FIELD_OFFSET))


def unpack_keys(keys: Tensor) -> Tensor:
    """keys: (N,) int64 from ``pack_keys`` -> (N, 4) int64 coords."""
    b = keys >> _BATCH_SHIFT
    x = ((keys >> (2 * _FIELD_BITS)) & _FIELD_MASK) - _FIELD_OFFSET
    y = ((keys >> _FIELD_BITS) & _FIELD_MASK) - _FIELD_OFFSET
    z = (keys & _FIELD_MASK) - _FIELD_OFFSET
    return torch.stack([b, x, y, z], dim=1)


def kernel_offsets(kernel_size: int, device: torch.device | str | None = None) -> Tensor:
    """(K**3, 3) int64 offsets (x, y, z) in units of the input stride, in weight-index order."""
    device = torch.device("cpu") if device is None else torch.device(device)
    return _kernel_offsets(kernel_size, device).clone()  # a copy: the cached one stays as built


@functools.cache
def _kernel_offsets(kernel_size: int, device: torch.device) -> Tensor:
    center = kernel_size // 2 if kernel_size % 2 else 0
    r = torch.arange(kernel_size, device=device) - center
    return torch.stack(torch.meshgrid(r, r, r, indexing="ij"), dim=-1).reshape(-1, 3)


def _offset_keys(offsets: Tensor) -> Tensor:
    """offsets (K, 3) int64 -> (K,) int64 key(c + d) - key(c), valid while no field over- or
    underflows."""
    return (offsets[:, 0] << (2 * _FIELD_BITS)) + (offsets[:, 1] << _FIELD_BITS) + offsets[:, 2]


def _check_coords(coords: Tensor, tensor_stride: int, name: str = "coords") -> None:
    """Entry-point validation of user coordinates; internals then trust them."""
    if not isinstance(coords, Tensor) or coords.dtype != torch.int64 or coords.ndim != 2 \
            or coords.shape[1] != 4:
        desc = f"{coords.dtype} {tuple(coords.shape)}" if isinstance(coords, Tensor) else type(coords)
        raise ValueError(f"{name} must be an (N, 4) int64 tensor [batch, x, y, z], got {desc}")
    if len(coords) == 0:
        raise ValueError(f"{name} must hold at least one site")
    if tensor_stride not in TENSOR_STRIDES:
        raise ValueError(f"tensor_stride must be one of {TENSOR_STRIDES}, got {tensor_stride}")
    b, xyz = coords[:, 0], coords[:, 1:]
    b_min, b_max = int(b.min()), int(b.max())
    if b_min < 0 or b_max >= MAX_BATCH:
        raise ValueError(f"{name} batch indices must be in [0, {MAX_BATCH}), got [{b_min}, {b_max}]")
    c_min, c_max = int(xyz.min()), int(xyz.max())
    if c_min < -COORD_LIMIT or c_max >= COORD_LIMIT:
        raise ValueError(f"{name} x, y, z must be in [{-COORD_LIMIT}, {COORD_LIMIT}) base voxels, "
                         f"got [{c_min}, {c_max}]")
    if tensor_stride > 1 and bool((xyz % tensor_stride).any()):
        raise ValueError(f"{name} at tensor_stride {tensor_stride} must be multiples of {tensor_stride}")


# -- kernel maps and their cache -------------------------------------------------------------
@dataclass(frozen=True)
class KernelMap:
    """Input-output pairs of one sparse convolution, grouped by kernel offset.

    in_idx, out_idx: (P,) int64 rows of the input and output features; pairs of offset
    ``offsets[g]`` are the g-th run of ``counts[g]`` entries (empty offsets are left out).
    identity: weight index whose pairs are (i, i) for every site (submanifold centre), kept
    out of in_idx/out_idx so that it costs one plain matmul; None when there is none.
    """

    in_idx: Tensor
    out_idx: Tensor
    offsets: tuple[int, ...]
    counts: tuple[int, ...]
    num_out: int
    identity: int | None = None

    @property
    def pairs_per_offset(self) -> float:
        """The mean pairs of an offset that has any (the identity's left out)."""
        return len(self.in_idx) / max(len(self.offsets), 1)

    @functools.cached_property
    def segments(self) -> tuple[Tensor, Tensor]:
        """(S,) weight index and (S + 1,) first pair of each offset's run, int64: the runs as
        the native kernel takes them."""
        device = self.in_idx.device
        starts = torch.zeros(len(self.counts) + 1, dtype=torch.int64, device=device)
        starts[1:] = torch.tensor(self.counts, dtype=torch.int64, device=device).cumsum(0)
        return torch.tensor(self.offsets, dtype=torch.int64, device=device), starts


@dataclass(frozen=True)
class _SortedKeys:
    keys: Tensor  # (N,) int64 keys of the sites, in site order
    sorted_keys: Tensor  # (N,) int64 ascending
    order: Tensor | None  # (N,) int64 site of sorted_keys[i]; None when already sorted


class MapCache:
    """Kernel maps, sorted keys and downsampled coordinates of one family of sparse tensors.

    Entries are keyed by the identity of the coordinate tensors they were built from plus
    the layer's parameters, and hold references to those tensors so that an id is never
    reused while its entry lives. Every tensor derived from one input shares its cache, so
    the layers of a network that run on the same coordinates build each map once.
    """

    def __init__(self) -> None:
        self._entries: dict[tuple, tuple[tuple[Tensor, ...], object]] = {}

    def __len__(self) -> int:
        return len(self._entries)

    def clear(self) -> None:
        self._entries.clear()

    def get(self, tag: str, tensors: tuple[Tensor, ...], params: tuple, build: Callable[[], object]):
        """The cached value for (tag, identity of tensors, params), built on first use."""
        key = (tag, tuple(id(t) for t in tensors), params)
        entry = self._entries.get(key)
        if entry is None:
            entry = (tensors, build())
            self._entries[key] = entry
        return entry[1]

    def put(self, tag: str, tensors: tuple[Tensor, ...], params: tuple, value: object) -> None:
        self._entries[(tag, tuple(id(t) for t in tensors), params)] = (tensors, value)

    # -- derived coordinates ----------------------------------------------------------------
    def sorted_keys(self, coords: Tensor) -> _SortedKeys:
        def build() -> _SortedKeys:
            keys = pack_keys(coords)
            sorted_keys, order = torch.sort(keys)
            return _SortedKeys(keys, sorted_keys, order)

        return self.get("keys", (coords,), (), build)

    def coarse_coords(self, coords: Tensor, tensor_stride: int) -> Tensor:
        """(M, 4) int64 sites at 2 * tensor_stride: unique(floor(c / 2s) * 2s), key-sorted."""

        def build() -> Tensor:
            step = 2 * tensor_stride
            coarse = coords.clone()
            coarse[:, 1:] = torch.div(coords[:, 1:], step, rounding_mode="floor") * step
            keys = torch.unique(pack_keys(coarse), sorted=True)
            out = unpack_keys(keys)
            self.put("keys", (out,), (), _SortedKeys(keys, keys, None))
            return out

        return self.get("coarse", (coords,), (tensor_stride,), build)

    # -- maps -------------------------------------------------------------------------------
    def submanifold_map(self, coords: Tensor, kernel_size: int, tensor_stride: int) -> KernelMap:
        def build() -> KernelMap:
            num_offsets = kernel_size**3
            center = num_offsets // 2
            if center == 0:  # kernel 1: the identity only
                empty = coords.new_empty(0)
                return KernelMap(empty, empty, (), (), num_out=len(coords), identity=0)
            # Offset -d pairs are offset d pairs swapped, and index K^3-1-k holds -d: query half.
            half = kernel_offsets(kernel_size, coords.device)[:center] * tensor_stride
            rows, other, counts = self._match(coords, half, coords, tensor_stride)
            keep = [k for k in range(center) if counts[k]]
            return KernelMap(
                in_idx=torch.cat([other, rows]), out_idx=torch.cat([rows, other]),
                offsets=tuple(keep) + tuple(num_offsets - 1 - k for k in keep),
                counts=tuple(counts[k] for k in keep) * 2, num_out=len(coords), identity=center)

        return self.get("sub", (coords,), (kernel_size, tensor_stride), build)

    def downsample_map(self, coords: Tensor, kernel_size: int, tensor_stride: int) -> KernelMap:
        def build() -> KernelMap:
            coarse = self.coarse_coords(coords, tensor_stride)
            offsets = kernel_offsets(kernel_size, coords.device) * tensor_stride
            rows, other, counts = self._match(coarse, offsets, coords, tensor_stride)
            return _grouped(in_idx=other, out_idx=rows, counts=counts, num_out=len(coarse))

        return self.get("down", (coords,), (kernel_size, tensor_stride), build)

    def upsample_map(self, coords: Tensor, target: Tensor, kernel_size: int, tensor_stride: int) -> KernelMap:
        """Transposed conv from ``coords`` at tensor_stride onto ``target`` at tensor_stride / 2."""

        def build() -> KernelMap:
            offsets = kernel_offsets(kernel_size, coords.device) * (tensor_stride // 2)
            rows, other, counts = self._match(coords, offsets, target, tensor_stride // 2)
            return _grouped(in_idx=rows, out_idx=other, counts=counts, num_out=len(target))

        return self.get("up", (coords, target), (kernel_size, tensor_stride), build)

    def occupancy(self, coords: Tensor, kernel_size: int, tensor_stride: int) -> Tensor:
        """(N, K**3) float32, 1 where a site's submanifold kernel offset holds a site, else 0
        (float: the stem's occupancy matmul takes it as it is)."""
        def build() -> Tensor:
            offsets = kernel_offsets(kernel_size, coords.device) * tensor_stride
            dense = self._lookup(coords, offsets, coords, tensor_stride)
            if dense is not None and native_conv.builds_maps(coords):
                return native_conv.occupancy(dense.table, dense.base_cells, dense.deltas)
            found = dense.find() if dense is not None else self._search(coords, offsets, coords)
            return (found >= 0).t().to(torch.float32)

        return self.get("occupancy", (coords,), (kernel_size, tensor_stride), build)

    def _lookup(self, base: Tensor, offsets: Tensor, sites: Tensor, step: int) -> _DenseTable | None:
        """The queries base + offsets against the dense table of the sites (at this step),
        None where there is none or a query leaves its box (then a binary search serves)."""
        table = self.get("table", (sites,), (step,), lambda: _SiteTable.build(sites, step))
        return None if table is None else table.lookup(base, offsets)

    def _search(self, base: Tensor, offsets: Tensor, sites: Tensor) -> Tensor:
        """(K, M) index of the site at base + offset, -1 where none, by binary search in the
        sites' sorted keys (for boxes too large for a dense table)."""
        sorted_sites = self.sorted_keys(sites)
        query = _offset_keys(offsets)[:, None] + pack_keys(base)[None, :]  # (K, M)
        pos = torch.searchsorted(sorted_sites.sorted_keys, query)
        pos.clamp_(max=len(sites) - 1)
        hit = sorted_sites.sorted_keys[pos] == query
        if sorted_sites.order is not None:
            pos = sorted_sites.order[pos]
        return torch.where(hit, pos, -1)

    def _match(self, base: Tensor, offsets: Tensor, sites: Tensor,
               step: int) -> tuple[Tensor, Tensor, list[int]]:
        """Find every site at base + offset.

        base: (M, 4) coords; offsets: (K, 3) int64 in base voxels; sites: (N, 4) coords, all
        multiples of step, as base is. Returns rows (P,) int64 into base, other (P,) int64 into
        the sites, both grouped by offset (row-ascending inside a group), and counts: K ints,
        the pairs per offset. A dense table of the sites' box when it is small (most layers):
        one lookup per query instead of a binary search, on the CPU in the native kernel's
        loop; the same pairs every way.
        """
        dense = self._lookup(base, offsets, sites, step)
        if dense is not None and native_conv.builds_maps(base):
            return native_conv.match_pairs(dense.table, dense.base_cells, dense.deltas)
        found = dense.find() if dense is not None else self._search(base, offsets, sites)
        # (K, M) offset-major: one flat nonzero lists the pairs grouped by offset, 2x faster
        # than a 2-D nonzero on the transpose.
        hit = found >= 0
        flat = hit.view(-1).nonzero().squeeze(1)
        other = found.view(-1).index_select(0, flat).to(torch.int64)
        return flat % len(base), other, hit.sum(1).tolist()


@dataclass(frozen=True)
class _SiteTable:
    """A dense table of a box of cells around sites, padded by TABLE_MARGIN steps: the site
    of each cell, one cell every step from lo, extent cells along x, y, z, per batch."""

    table: Tensor  # (cells,) int32 site index, -1 where none
    lo: list[int]
    extent: list[int]
    num_batches: int
    step: int

    @classmethod
    def build(cls, sites: Tensor, step: int) -> _SiteTable | None:
        """The table of these sites (multiples of step), None where it would exceed
        DENSE_CELLS_PER_SITE cells a site."""
        margin = TABLE_MARGIN * step
        lo = (sites[:, 1:].amin(0) - margin).tolist()
        hi = (sites[:, 1:].amax(0) + margin).tolist()
        extent = [(h - low) // step + 1 for low, h in zip(lo, hi, strict=True)]
        num_batches = int(sites[:, 0].max()) + 1
        cells = num_batches * math.prod(extent)
        if cells > DENSE_CELLS_PER_SITE * len(sites):
            return None
        table = torch.full((cells,), -1, dtype=torch.int32, device=sites.device)
        out = cls(table, lo, extent, num_batches, step)
        table[out.cells(sites, [0, 0, 0], [0, 0, 0])] = torch.arange(len(sites), dtype=torch.int32,
                                                                     device=sites.device)
        return out

    def cells(self, coords: Tensor, reach_lo: list[int], reach_hi: list[int]) -> Tensor | None:
        """(N,) int64 cell of each site of coords (N, 4), None where a site with its reach
        (steps along x, y, z) leaves the box."""
        if native_conv.builds_maps(coords):
            return native_conv.table_cells(coords, self.lo, self.extent, self.num_batches, self.step,
                                           reach_lo, reach_hi)
        batch, offset = coords[:, 0], coords[:, 1:] - coords.new_tensor(self.lo)
        index = torch.div(offset, self.step, rounding_mode="floor")
        inside = (bool((offset % self.step == 0).all())
                  and bool(((batch >= 0) & (batch < self.num_batches)).all())
                  and bool((index + coords.new_tensor(reach_lo) >= 0).all())
                  and bool((index + coords.new_tensor(reach_hi) < coords.new_tensor(self.extent)).all()))
        if not inside:
            return None
        ex, ey, ez = self.extent
        return ((batch * ex + index[:, 0]) * ey + index[:, 1]) * ez + index[:, 2]

    def lookup(self, base: Tensor, offsets: Tensor) -> _DenseTable | None:
        """The queries base + offsets (K, 3), None where one leaves the box."""
        steps = torch.div(offsets, self.step, rounding_mode="floor")
        base_cells = self.cells(base, steps.amin(0).tolist(), steps.amax(0).tolist())
        if base_cells is None:
            return None
        strides = offsets.new_tensor([self.extent[1] * self.extent[2], self.extent[2], 1])
        return _DenseTable(self.table, base_cells, (steps * strides).sum(1))


@dataclass(frozen=True)
class _DenseTable:
    """Queries against a ``_SiteTable``: the site of each cell, the queries' cells."""

    table: Tensor  # (cells,) int32 site index, -1 where none
    base_cells: Tensor  # (M,) int64 cell of each query base site
    deltas: Tensor  # (K,) int64 cell step of each offset

    def find(self) -> Tensor:
        """(K, M) index of the site at base + offset, -1 where none."""
        return self.table[self.deltas[:, None] + self.base_cells[None, :]]


def ones_input_conv(x: SparseTensor, conv: SparseConv3d, norm: SparseBatchNorm | None = None) -> SparseTensor:
    """``conv(x, norm=norm)`` for a submanifold conv when every feature of x is 1.0 (a
    network's input of ones): each output sums W[k] over its occupied offsets k, i.e. the
    sites' occupancy (N, K**3) times the weight summed over its input channels. One matmul
    instead of K**3 - 1 per-offset products and a scatter of every pair (the 5**3 stem: 16 %
    of a detection's backbone). Equal to conv(x) up to float summation order."""
    if conv.stride != 1:
        raise ValueError(f"ones_input_conv needs a submanifold conv (stride 1), got stride {conv.stride}")
    weight, bias, norm = conv.folded(norm)
    occupied = x.maps.occupancy(x.coords, conv.kernel_size, x.tensor_stride).to(weight.dtype)
    out = x.with_feats(occupied.mm(weight.sum(1)) if bias is None
                       else torch.addmm(bias, occupied, weight.sum(1)))
    return out if norm is None else norm(out)


def _grouped(in_idx: Tensor, out_idx: Tensor, counts: list[int], num_out: int) -> KernelMap:
    keep = [k for k, n in enumerate(counts) if n]
    return KernelMap(in_idx, out_idx, tuple(keep), tuple(counts[k] for k in keep), num_out)


def apply_kernel_map(feats: Tensor, weight: Tensor, kmap: KernelMap, bias: Tensor | None = None) -> Tensor:
    """out[o] = bias + sum over pairs (i, o, k) of feats[i] @ weight[k], differentiable in
    feats, weight and bias.

    feats: (N_in, Cin) float; weight: (K**3, Cin, Cout) same dtype; bias: (Cout,) or None ->
    (num_out, Cout).
    """
    return _KernelMapConv.apply(feats, weight, bias, kmap)


class _KernelMapConv(torch.autograd.Function):
    """Gather -> per-offset matmul -> scatter, with a hand-written backward.

    Autograd through index_select/split/cat/unbind would work too; this writes each matmul
    into one buffer (no cat copy), recomputes the gather in backward instead of keeping it,
    skips the input gradient where none is needed (the network's input) and sums the weight
    gradient with one matmul per offset.
    """

    @staticmethod
    def forward(ctx, feats: Tensor, weight: Tensor, bias: Tensor | None, kmap: KernelMap) -> Tensor:
        ctx.save_for_backward(feats, weight)
        ctx.kmap = kmap
        cout = weight.shape[2]
        # The sum starts from the bias: it costs no pass of its own.
        if kmap.identity is not None:
            out = (feats.mm(weight[kmap.identity]) if bias is None
                   else torch.addmm(bias, feats, weight[kmap.identity]))
        elif bias is None:
            out = feats.new_zeros((kmap.num_out, cout))
        else:
            out = bias.expand(kmap.num_out, cout).clone()
        if kmap.offsets and native_conv.applies(feats, weight, kmap.pairs_per_offset):
            native_conv.kernel_map_conv_(out, feats, weight, kmap.in_idx, kmap.out_idx, *kmap.segments)
        elif kmap.offsets:
            gathered = feats.index_select(0, kmap.in_idx)
            products = feats.new_empty((len(kmap.in_idx), weight.shape[2]))
            for k, rows in _segments(kmap):
                torch.mm(gathered[rows], weight[k], out=products[rows])
            out.index_add_(0, kmap.out_idx, products)
        return out

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad_out: Tensor) -> tuple[Tensor | None, Tensor | None, Tensor | None, None]:
        feats, weight = ctx.saved_tensors
        kmap: KernelMap = ctx.kmap
        need_feats, need_weight, need_bias = ctx.needs_input_grad[:3]
        grad_out = grad_out.contiguous()
        grad_feats = grad_weight = None
        grad_bias = grad_out.sum(0) if need_bias else None
        if need_weight:
            grad_weight = torch.zeros_like(weight)
        if kmap.identity is not None:
            if need_feats:
                grad_feats = grad_out.mm(weight[kmap.identity].t())
            if need_weight:
                torch.mm(feats.t(), grad_out, out=grad_weight[kmap.identity])
        elif need_feats:
            grad_feats = feats.new_zeros(feats.shape)
        if not kmap.offsets:
            return grad_feats, grad_weight, grad_bias, None
        weight_t = weight.transpose(1, 2)
        # The input gradient is the same sum with the pairs reversed and W[k] transposed.
        native_feats = need_feats and native_conv.applies(grad_out, weight_t, kmap.pairs_per_offset)
        if native_feats:
            native_conv.kernel_map_conv_(grad_feats, grad_out, weight_t, kmap.out_idx, kmap.in_idx,
                                         *kmap.segments)
        native_weight = need_weight and native_conv.applies(feats, weight, kmap.pairs_per_offset)
        if native_weight:
            native_conv.kernel_map_weight_grad_(grad_weight, feats, grad_out, kmap.in_idx, kmap.out_idx,
                                                *kmap.segments)
        torch_feats, torch_weight = need_feats and not native_feats, need_weight and not native_weight
        if torch_feats or torch_weight:
            grad_rows = grad_out.index_select(0, kmap.out_idx)  # (P, Cout)
            gathered = feats.index_select(0, kmap.in_idx) if torch_weight else None
            grad_in_rows = feats.new_empty((len(kmap.in_idx), feats.shape[1])) if torch_feats else None
            for k, rows in _segments(kmap):
                if torch_feats:
                    torch.mm(grad_rows[rows], weight_t[k], out=grad_in_rows[rows])
                if torch_weight:
                    torch.mm(gathered[rows].t(), grad_rows[rows], out=grad_weight[k])
            if torch_feats:
                grad_feats.index_add_(0, kmap.in_idx, grad_in_rows)
        return grad_feats, grad_weight, grad_bias, None


def _segments(kmap: KernelMap):
    """(weight index, row slice) of each offset's run of pairs."""
    start = 0
    for k, n in zip(kmap.offsets, kmap.counts, strict=True):
        yield k, slice(start, start + n)
        start += n


# -- the tensor ------------------------------------------------------------------------------
class SparseTensor:
    """Features on sparse voxel sites.

    coords: (N, 4) int64 [batch, x, y, z] in base voxels, unique, multiples of tensor_stride.
    feats: (N, C) floating point, on the device of coords.
    tensor_stride: 1, 2, 4, 8 or 16.
    maps: the MapCache shared with every tensor derived from this one (a new one if None).
    The constructor validates its arguments; layers derive outputs without re-checking.
    Maps are cached by the identity of ``coords``: never change coords in place.
    """

    __slots__ = ("coords", "feats", "tensor_stride", "maps")

    def __init__(self, coords: Tensor, feats: Tensor, tensor_stride: int = 1,
                 maps: MapCache | None = None) -> None:
        _check_coords(coords, tensor_stride)
        if not isinstance(feats, Tensor) or feats.ndim != 2 or not feats.is_floating_point():
            desc = f"{feats.dtype} {tuple(feats.shape)}" if isinstance(feats, Tensor) else type(feats)
            raise ValueError(f"feats must be an (N, C) floating-point tensor, got {desc}")
        if len(feats) != len(coords):
            raise ValueError(f"feats has {len(feats)} rows but coords has {len(coords)} sites")
        if feats.device != coords.device:
            raise ValueError(f"feats on {feats.device} but coords on {coords.device}")
        maps = MapCache() if maps is None else maps
        sk = maps.sorted_keys(coords)
        if bool((sk.sorted_keys[1:] == sk.sorted_keys[:-1]).any()):
            raise ValueError("coords hold duplicate sites; merge them first (sparse_quantize)")
        self._set(coords, feats, tensor_stride, maps)

    def _set(self, coords: Tensor, feats: Tensor, tensor_stride: int, maps: MapCache) -> None:
        self.coords = coords
        self.feats = feats
        self.tensor_stride = tensor_stride
        self.maps = maps

    @classmethod
    def _derived(cls, coords: Tensor, feats: Tensor, tensor_stride: int, maps: MapCache) -> SparseTensor:
        out = object.__new__(cls)
        out._set(coords, feats, tensor_stride, maps)
        return out

    def with_feats(self, feats: Tensor) -> SparseTensor:
        """Same sites and cache, new feats (N, C')."""
        if feats.ndim != 2 or len(feats) != len(self.coords):
            raise ValueError(f"feats must be ({len(self.coords)}, C), got {tuple(feats.shape)}")
        return SparseTensor._derived(self.coords, feats, self.tensor_stride, self.maps)

    @property
    def num_sites(self) -> int:
        return len(self.coords)

    @property
    def num_channels(self) -> int:
        return self.feats.shape[1]

    @property
    def device(self) -> torch.device:
        return self.coords.device

    def __repr__(self) -> str:
        return (f"SparseTensor(sites={self.num_sites}, channels={self.num_channels}, "
                f"tensor_stride={self.tensor_stride}, dtype={self.feats.dtype}, device={self.device})")


def sparse_cat(a: SparseTensor, b: SparseTensor) -> SparseTensor:
    """Channel concatenation [a.feats, b.feats] of two tensors on the same sites (UNet skips)."""
    if a.tensor_stride != b.tensor_stride:
        raise ValueError(f"tensor strides differ: {a.tensor_stride} and {b.tensor_stride}")
    if a.coords is not b.coords and not torch.equal(a.coords, b.coords):
        raise ValueError("sparse_cat needs the same sites in the same order")
    return a.with_feats(torch.cat([a.feats, b.feats], dim=1))


# -- layers ----------------------------------------------------------------------------------
class SparseConv3d(nn.Module):
    """Sparse 3D convolution; see the module docstring for the three kinds and conventions.

    stride 1: submanifold, odd kernel_size (1, 3, 5, ...); output sites = input sites.
    stride 2, transposed=False: downsampling, kernel_size 2 or 3; tensor_stride doubles.
    stride 2, transposed=True: upsampling onto ``target`` sites, kernel_size 2 or 3;
    tensor_stride halves.
    weight: (K**3, in_channels, out_channels); bias: (out_channels,) or None.
    """

    def __init__(self, in_channels: int, out_channels: int, kernel_size: int, stride: int = 1,
                 bias: bool = False, transposed: bool = False) -> None:
        super().__init__()
        if in_channels < 1 or out_channels < 1:
            raise ValueError(f"channels must be >= 1, got {in_channels} -> {out_channels}")
        if stride not in (1, 2):
            raise ValueError(f"stride must be 1 or 2, got {stride}")
        if stride == 1 and (transposed or kernel_size < 1 or kernel_size % 2 == 0):
            raise ValueError(f"stride 1 is submanifold: odd kernel_size, not transposed; got "
                             f"kernel_size={kernel_size}, transposed={transposed}")
        if stride == 2 and kernel_size not in (2, 3):
            raise ValueError(f"stride 2 needs kernel_size 2 or 3, got {kernel_size}")
        self.in_channels, self.out_channels = in_channels, out_channels
        self.kernel_size, self.stride, self.transposed = kernel_size, stride, transposed
        self.weight = nn.Parameter(torch.empty(kernel_size**3, in_channels, out_channels))
        self.bias = nn.Parameter(torch.empty(out_channels)) if bias else None
        self._fold = FoldCache()
        self.reset_parameters()

    def reset_parameters(self) -> None:
        """He normal on the number of terms each output sums: Cin * (K / stride)^3 on average."""
        taps = self.kernel_size**3 / (self.stride**3 if self.transposed else 1)
        nn.init.normal_(self.weight, std=math.sqrt(2.0 / (self.in_channels * taps)))
        if self.bias is not None:
            nn.init.zeros_(self.bias)

    def forward(self, x: SparseTensor, target: SparseTensor | Tensor | None = None,
                norm: SparseBatchNorm | None = None) -> SparseTensor:
        """x: SparseTensor (N, in_channels); target: the output sites of a transposed conv,
        a SparseTensor at x.tensor_stride / 2 or its (M, 4) int64 coords; norm: a BatchNorm
        of the output, folded into the weight and bias in eval mode. Returns the output."""
        if x.num_channels != self.in_channels:
            raise ValueError(f"expected {self.in_channels} input channels, got {x.num_channels}")
        s, k = x.tensor_stride, self.kernel_size
        if self.stride == 1:
            coords, stride = x.coords, s
            kmap = x.maps.submanifold_map(x.coords, k, s)
        elif not self.transposed:
            if 2 * s not in TENSOR_STRIDES:
                raise ValueError(f"cannot downsample past tensor_stride {TENSOR_STRIDES[-1]}, input has {s}")
            coords, stride = x.maps.coarse_coords(x.coords, s), 2 * s
            kmap = x.maps.downsample_map(x.coords, k, s)
        else:
            coords, stride = self._target_coords(x, target), s // 2
            kmap = x.maps.upsample_map(x.coords, coords, k, s)
        weight, bias, norm = self.folded(norm)
        out = apply_kernel_map(x.feats, weight, kmap, bias)
        out = SparseTensor._derived(coords, out, stride, x.maps)
        return out if norm is None else norm(out)

    def folded(self, norm: SparseBatchNorm | None) -> tuple[Tensor, Tensor | None, SparseBatchNorm | None]:
        """(weight, bias, the norm still to apply): the norm folded in where it folds."""
        return self._fold(self.weight, self.bias, norm)

    def _target_coords(self, x: SparseTensor, target: SparseTensor | Tensor | None) -> Tensor:
        if x.tensor_stride == 1:
            raise ValueError("a transposed conv needs an input at tensor_stride >= 2, got 1")
        fine = x.tensor_stride // 2
        if isinstance(target, SparseTensor):
            if target.tensor_stride != fine:
                raise ValueError(f"target must be at tensor_stride {fine}, got {target.tensor_stride}")
            return target.coords
        if target is None:
            raise ValueError("a transposed conv needs target sites (the encoder's finer tensor)")
        _check_coords(target, fine, "target")
        if target.device != x.device:
            raise ValueError(f"target on {target.device} but input on {x.device}")
        return target

    def extra_repr(self) -> str:
        kind = "transposed" if self.transposed else ("submanifold" if self.stride == 1 else "down")
        return (f"{self.in_channels}, {self.out_channels}, kernel_size={self.kernel_size}, "
                f"stride={self.stride}, {kind}, bias={self.bias is not None}")


class SparseBatchNorm(nn.BatchNorm1d):
    """BatchNorm1d over the feats (N, C) of a SparseTensor: statistics over all sites."""

    def forward(self, x: SparseTensor) -> SparseTensor:  # type: ignore[override]
        return x.with_feats(super().forward(x.feats))


class SparseReLU(nn.Module):
    """ReLU on the feats of a SparseTensor; ``inplace`` overwrites them (nn.ReLU's option)."""

    def __init__(self, inplace: bool = False) -> None:
        super().__init__()
        self.inplace = inplace

    def forward(self, x: SparseTensor) -> SparseTensor:
        return x.with_feats(torch.relu_(x.feats) if self.inplace else torch.relu(x.feats))


# -- voxelisation ----------------------------------------------------------------------------
def sparse_quantize(points: Tensor | Sequence[Tensor], voxel_size: float) -> tuple[Tensor, Tensor]:
    """Voxelise a batch of clouds: voxel (b, floor(p / voxel_size)) for every point.

    points: (B, N, 3) float, or a sequence of B (N_b, 3) float tensors (clouds of different
    sizes), metres; voxel_size: metres.
    Returns coords (V, 4) int64 [batch, x, y, z], unique and sorted by (batch, x, y, z), and
    inverse (sum N_b,) int64: the voxel of each point, points in batch-major order.
    """
    if not voxel_size > 0:
        raise ValueError(f"voxel_size must be > 0, got {voxel_size}")
    clouds = list(points.unbind(0)) if isinstance(points, Tensor) and points.ndim == 3 else list(points)
    if not clouds or any(c.ndim != 2 or c.shape[1] != 3 or not c.is_floating_point() for c in clouds):
        raise ValueError("points must be (B, N, 3) float or a non-empty sequence of (N_b, 3) float")
    if len(clouds) > MAX_BATCH:
        raise ValueError(f"at most {MAX_BATCH} clouds, got {len(clouds)}")
    xyz = torch.cat(clouds)
    if len(xyz) == 0:
        raise ValueError("points must hold at least one point")
    if not bool(torch.isfinite(xyz).all()):
        raise ValueError("points must be finite")
    grid = torch.floor(xyz.double() / voxel_size)  # float64: exact floor for any float32 input
    g_min, g_max = float(grid.min()), float(grid.max())
    if g_min < -COORD_LIMIT or g_max >= COORD_LIMIT:
        raise ValueError(f"points span voxels [{g_min:.0f}, {g_max:.0f}] at voxel_size {voxel_size}; "
                         f"the limit is [{-COORD_LIMIT}, {COORD_LIMIT}) ({COORD_LIMIT * voxel_size:g} m)")
    batch = torch.repeat_interleave(torch.arange(len(clouds), device=xyz.device),
                                    torch.tensor([len(c) for c in clouds], device=xyz.device))
    keys = pack_keys(torch.cat([batch[:, None], grid.long()], dim=1))
    unique_keys, inverse = torch.unique(keys, sorted=True, return_inverse=True)
    return unpack_keys(unique_keys), inverse


def voxel_mean(point_feats: Tensor, inverse: Tensor, num_voxels: int) -> Tensor:
    """Average point features into their voxels.

    point_feats: (P, C) float; inverse: (P,) int64 from sparse_quantize -> (num_voxels, C).
    """
    sums = point_feats.new_zeros((num_voxels, point_feats.shape[1])).index_add_(0, inverse, point_feats)
    counts = torch.bincount(inverse, minlength=num_voxels).clamp_(min=1).to(point_feats.dtype)
    return sums / counts[:, None]


def devoxelize(x: SparseTensor | Tensor, inverse: Tensor) -> Tensor:
    """Per-point features: x's feats (V, C) (or a (V, C) tensor) at inverse (P,) -> (P, C)."""
    feats = x.feats if isinstance(x, SparseTensor) else x
    return feats.index_select(0, inverse)

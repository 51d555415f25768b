"""Dense conv3d / conv_transpose3d as the reference of a sparse conv, and the rounding bound
a sparse result must keep to it.

The dense reference scatters the sparse sites into a (B, C, D, D, D) grid whose index is
coords / tensor_stride - LOW; LOW is even so that stride-2 grid cells line up with the sparse
cells floor(c / 2s) * 2s, also for negative coordinates.

The bound: a sum of n products computed in a float format of unit roundoff u (eps / 2), in
any order and with or without fused multiply-adds, is within gamma_n = n u / (1 - n u) of
the sum of the |products| (Higham, Accuracy and Stability of Numerical Algorithms, eq. 3.5);
the dense conv's products with empty cells are exact zeros and add exactly. The sparse and
the dense sum of an element may thus differ by 2 gamma_n sum |a_i b_i|, about n eps
sum |a_i b_i|, with n and sum |a_i b_i| of that element, found by running the reference on
ones and on the operands' magnitudes (whose own rounding, all terms positive, is a factor
within 1 / (1 - gamma_n)). That holds on every CPU and build target; a fixed tolerance holds
only where the sums round as on the developers' machines.
"""

from __future__ import annotations

import functools

import torch
from torch import Tensor
from torch.nn import functional

from graspd.models.sparse_conv import SparseConv3d, SparseTensor

BATCH = 2


def random_coords(gen: torch.Generator, size: int, per_batch: int, stride: int = 1) -> Tensor:
    """(BATCH * per_batch, 4) int64 unique sites in a size^3 grid centred on 0, at ``stride``."""
    rows = []
    for b in range(BATCH):
        cells = torch.randperm(size**3, generator=gen)[:per_batch]
        xyz = torch.stack([cells // size**2, cells // size % size, cells % size], dim=1) - size // 2
        rows.append(torch.cat([torch.full((per_batch, 1), b), xyz * stride], dim=1))
    coords = torch.cat(rows)
    return coords[torch.randperm(len(coords), generator=gen)]  # any order is allowed


def densify(coords: Tensor, feats: Tensor, stride: int, size: int) -> Tensor:
    """Differentiable scatter of feats (N, C) into (BATCH, C, size, size, size)."""
    g = coords[:, 1:] // stride + size // 2
    dense = feats.new_zeros((BATCH, size, size, size, feats.shape[1]))
    dense = dense.index_put((coords[:, 0], g[:, 0], g[:, 1], g[:, 2]), feats)
    return dense.permute(0, 4, 1, 2, 3)


def read_dense(dense: Tensor, coords: Tensor, stride: int, size: int) -> Tensor:
    """dense (BATCH, C, size^3) at sites coords (M, 4) on a grid of spacing ``stride`` -> (M, C)."""
    g = coords[:, 1:] // stride + size // 2
    return dense.permute(0, 2, 3, 4, 1)[coords[:, 0], g[:, 0], g[:, 1], g[:, 2]]


def dense_weight(weight: Tensor, conv: SparseConv3d) -> Tensor:
    """(K^3, Cin, Cout) -> conv_transpose3d's (Cin, Cout, K, K, K) or conv3d's (Cout, Cin, K, K, K)."""
    k = conv.kernel_size
    w = weight.reshape(k, k, k, *weight.shape[1:])
    return w.permute(3, 4, 0, 1, 2) if conv.transposed else w.permute(4, 3, 0, 1, 2)


def dense_conv(conv: SparseConv3d, x: SparseTensor, out_coords: Tensor, size: int, feats: Tensor,
               weight: Tensor, bias: Tensor | None, grad_out: Tensor) -> list[Tensor]:
    """conv's dense counterpart with these operands (sparse layouts, any channels) at the sites
    of x, read at out_coords, and the gradients of sum(out * grad_out): [out, d feats, d weight
    (+ d bias)]."""
    feats, weight = feats.clone().requires_grad_(True), weight.clone().requires_grad_(True)
    dense_in = densify(x.coords, feats, x.tensor_stride, size)
    w = dense_weight(weight, conv)
    k, s = conv.kernel_size, x.tensor_stride
    if conv.stride == 1:
        dense_out = functional.conv3d(dense_in, w, padding=k // 2)
        out_spacing, out_size = s, size
    elif not conv.transposed:
        dense_out = functional.conv3d(dense_in, w, stride=2, padding=k // 2 if k % 2 else 0)
        out_spacing, out_size = 2 * s, size // 2
    else:
        pad = k // 2 if k % 2 else 0
        dense_out = functional.conv_transpose3d(dense_in, w, stride=2, padding=pad,
                                                output_padding=2 * pad + 2 - k)
        out_spacing, out_size = s // 2, 2 * size
    out = read_dense(dense_out, out_coords, out_spacing, out_size)
    leaves = [feats, weight]
    if bias is not None:
        bias = bias.clone().requires_grad_(True)
        out = out + bias
        leaves.append(bias)
    (out * grad_out).sum().backward()
    return [out.detach(), *(leaf.grad for leaf in leaves)]


def assert_within_rounding(got: Tensor, reference: Tensor, magnitude: Tensor, terms: Tensor,
                           name: str) -> None:
    """|got - reference| <= 2 gamma_n magnitude / (1 - gamma_n) = n eps magnitude / (1 - n eps),
    element by element, n = terms (module docstring)."""
    error = (got.detach().double() - reference.double()).abs()
    terms = terms.double().expand_as(error)
    n_eps = terms * torch.finfo(got.dtype).eps
    bound = n_eps / (1 - n_eps) * magnitude.double()
    if not bool((error <= bound).all()):
        worst = int(torch.argmax(error - bound))
        raise AssertionError(f"{name}: element {worst} off by {float(error.flatten()[worst]):.3g}, over its "
                             f"rounding bound {float(bound.flatten()[worst]):.3g} "
                             f"({int(terms.flatten()[worst])} terms)")


def term_counts(conv: SparseConv3d, x: SparseTensor, out_coords: Tensor, size: int) -> list[Tensor]:
    """How many products each element of [out, d feats, d weight (+ d bias)] sums: one channel
    of ones counts the pairs an output site, an input site and a kernel offset take part in."""
    ones = functools.partial(torch.ones, dtype=x.feats.dtype)  # sums of small integers: exact
    pairs_out, pairs_in, pairs_offset = dense_conv(conv, x, out_coords, size, ones(len(x.coords), 1),
                                                   ones(conv.kernel_size**3, 1, 1), None,
                                                   ones(len(out_coords), 1))
    has_bias = conv.bias is not None
    terms = [conv.in_channels * pairs_out + has_bias, conv.out_channels * pairs_in,
             pairs_offset.expand(conv.weight.shape)]
    return terms + [ones(conv.out_channels) * len(out_coords)] if has_bias else terms


def run_both(conv: SparseConv3d, x: SparseTensor, size: int, target: Tensor | None = None) -> SparseTensor:
    """conv's output and the gradients of a random loss against the dense reference in the same
    dtype, each element within its rounding bound; returns the output."""
    gen = torch.Generator().manual_seed(1)
    feats = x.feats.detach().clone().requires_grad_(True)
    out = conv(x.with_feats(feats), target=target)
    grad_out = torch.randn(out.feats.shape, generator=gen, dtype=out.feats.dtype)
    (out.feats * grad_out).sum().backward()
    got = [out.feats, feats.grad, *(param.grad for param in conv.parameters())]
    operands = [x.feats.detach(), conv.weight.detach(), conv.bias, grad_out]
    if conv.bias is not None:
        operands[2] = conv.bias.detach()
    reference = dense_conv(conv, x, out.coords, size, *operands)
    magnitude = dense_conv(conv, x, out.coords, size, *(None if t is None else t.abs() for t in operands))
    terms = term_counts(conv, x, out.coords, size)
    names = ["output", "input gradient", "weight gradient", "bias gradient"][:len(got)]
    for name, *sums in zip(names, got, reference, magnitude, terms, strict=True):
        assert_within_rounding(*sums, name)
    return out

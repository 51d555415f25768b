"""Eval-mode BatchNorm folded into the layer before it (models/folding.py): the same outputs
as the unfolded layers, gradients where autograd records, and a cache that follows the
parameters."""

from __future__ import annotations

import pytest
import torch

from graspd.models import folding
from graspd.models.backbone import ResUNet
from graspd.models.config import model_config
from graspd.models.folding import FoldCache, fold_batch_norm
from graspd.models.network import GraspNetwork
from graspd.models.sparse_conv import (
    SparseBatchNorm,
    SparseConv3d,
    SparseTensor,
    ones_input_conv,
    sparse_quantize,
)
from tests.models.test_backbone import TINY, scene_batch
from tests.models.test_sparse_conv import random_coords


def trained_norm(channels: int, seed: int) -> SparseBatchNorm:
    """A BatchNorm in eval mode with running statistics and affine parameters away from 1, 0."""
    gen = torch.Generator().manual_seed(seed)
    norm = SparseBatchNorm(channels, eps=1e-3)
    with torch.no_grad():
        norm.running_mean.copy_(torch.randn(channels, generator=gen))
        norm.running_var.copy_(torch.rand(channels, generator=gen) + 0.2)
        norm.weight.copy_(torch.randn(channels, generator=gen))
        norm.bias.copy_(torch.randn(channels, generator=gen))
    return norm.eval()


def unfolded(monkeypatch) -> None:
    """The reference: every norm applied after its layer, as in training mode."""
    monkeypatch.setattr(folding, "folds", lambda norm: False)


@pytest.mark.parametrize("kind", ["submanifold", "down", "transposed", "ones"])
@pytest.mark.parametrize("bias", [False, True])
def test_folded_conv_equals_conv_then_norm(kind, bias, monkeypatch) -> None:
    gen = torch.Generator().manual_seed(3)
    stride = 2 if kind == "transposed" else 1
    coords = random_coords(gen, 12, 300, stride)
    cin = 1 if kind == "ones" else 8
    x = SparseTensor(coords, torch.randn(len(coords), cin, generator=gen), stride)
    fine = random_coords(gen, 24, 600, 1) if kind == "transposed" else None
    conv = {"submanifold": SparseConv3d(cin, 16, 3, bias=bias), "ones": SparseConv3d(cin, 16, 5, bias=bias),
            "down": SparseConv3d(cin, 16, 2, stride=2, bias=bias),
            "transposed": SparseConv3d(cin, 16, 2, stride=2, transposed=True, bias=bias)}[kind]
    if bias:
        torch.nn.init.normal_(conv.bias, generator=gen)
    norm = trained_norm(16, seed=4)
    if kind == "ones":
        x = x.with_feats(torch.ones_like(x.feats))

    def run() -> torch.Tensor:
        with torch.no_grad():
            return ones_input_conv(x, conv, norm).feats if kind == "ones" else conv(x, fine, norm=norm).feats

    folded = run()
    unfolded(monkeypatch)
    torch.testing.assert_close(folded, run(), rtol=1e-5, atol=1e-5)


def test_gradients_through_the_fold_equal_the_unfolded_ones(monkeypatch) -> None:
    """Eval mode with autograd recording (fine-tuning a frozen-statistics net): the fold is
    rebuilt per forward and its gradients reach the conv and the norm's affine parameters."""
    gen = torch.Generator().manual_seed(5)
    coords = random_coords(gen, 10, 200)
    x = SparseTensor(coords, torch.randn(len(coords), 8, generator=gen, dtype=torch.float64))
    conv, norm = SparseConv3d(8, 16, 3).double(), trained_norm(16, seed=6).double()

    def grads() -> list[torch.Tensor]:
        conv.zero_grad()
        norm.zero_grad()
        conv(x, norm=norm).feats.square().sum().backward()
        return [conv.weight.grad.clone(), norm.weight.grad.clone(), norm.bias.grad.clone()]

    folded = grads()
    unfolded(monkeypatch)
    for a, b in zip(folded, grads(), strict=True):
        torch.testing.assert_close(a, b, rtol=1e-10, atol=1e-10)


def test_the_cache_follows_the_parameters() -> None:
    conv, norm = SparseConv3d(4, 8, 3), trained_norm(8, seed=7)
    cache = FoldCache()
    with torch.no_grad():
        first = cache(conv.weight, None, norm)
        assert cache(conv.weight, None, norm) is first  # nothing changed: not recomputed
        for change in (lambda: conv.weight.mul_(2.0),  # an optimizer step
                       lambda: norm.running_var.add_(0.5),  # a statistics update
                       lambda: norm.load_state_dict(trained_norm(8, seed=8).state_dict())):
            change()
            got = cache(conv.weight, None, norm)
            expected = fold_batch_norm(conv.weight, None, norm)
            assert got is not first and got[2] is None
            assert all(torch.equal(a, b) for a, b in zip(got[:2], expected, strict=True))
            first = got
        other = torch.nn.Parameter(conv.weight.detach().clone())  # another tensor, same values and version
        assert cache(other, None, norm)[0] is not first[0]


def test_training_mode_does_not_fold() -> None:
    norm = trained_norm(8, seed=9).train()
    assert not folding.folds(norm)
    with pytest.raises(ValueError, match="eval mode"):
        fold_batch_norm(torch.ones(3, 8), None, norm)
    weight, bias = torch.ones(3, 8), torch.zeros(8)
    got = FoldCache()(weight, bias, norm)  # the layer as it is, the norm left to apply
    assert got[0] is weight and got[1] is bias and got[2] is norm
    unnormed = FoldCache()(weight, bias, None)
    assert unnormed[0] is weight and unnormed[1] is bias and unnormed[2] is None


def test_backbone_and_network_outputs_with_and_without_the_folds(monkeypatch) -> None:
    """The ResUNet and the whole grasp network in eval mode: folds, in-place ReLUs and the
    final conv applied at the seeds only give what the layers one by one give."""
    torch.manual_seed(0)
    x, _ = scene_batch((900, 500), seed=2)
    backbone = ResUNet(TINY)
    backbone.train()
    backbone(x)  # running statistics away from the initial ones
    backbone.eval()
    network = GraspNetwork(model_config("erf-cpu")).eval()
    network.train()
    points = torch.rand(1, 3000, 3) * 0.3 + torch.tensor([0.0, 0.0, 0.5])
    network(points)
    network.eval()

    def run():
        with torch.no_grad():
            return backbone(x).feats, network(points)

    feats, out = run()
    with torch.no_grad():  # GSNet's order: the backbone's final conv at every voxel, then the head
        coords, inverse = sparse_quantize(points, network.config.voxel_size)
        voxel_feats = network.backbone.forward_ones(coords).feats
        head = network.graspable(voxel_feats.t()[None])[0].t()[inverse]
    torch.testing.assert_close(out.objectness_logits[0], head[:, :2].t(), rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(out.graspness[0], head[:, 2], rtol=1e-5, atol=1e-5)
    unfolded(monkeypatch)
    feats_ref, out_ref = run()
    torch.testing.assert_close(feats, feats_ref, rtol=1e-5, atol=1e-5)
    assert torch.equal(out.seed_index, out_ref.seed_index)
    for name in ("objectness_logits", "graspness", "view_score", "score", "width"):
        torch.testing.assert_close(getattr(out, name), getattr(out_ref, name), rtol=1e-4, atol=1e-4, msg=name)

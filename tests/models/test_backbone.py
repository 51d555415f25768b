from __future__ import annotations

import pytest
import torch

from graspd.models import sparse_conv
from graspd.models.backbone import RESUNET_CPU, RESUNET_PAPER, ResUNet, ResUNetConfig
from graspd.models.sparse_conv import SparseTensor, sparse_quantize

TINY = ResUNetConfig(in_channels=3, out_channels=6, planes=(4, 6, 8, 8, 8, 6, 4, 4), init_channels=4)
VOXEL = 0.005


def surface_cloud(gen: torch.Generator, n: int) -> torch.Tensor:
    """(n, 3) float32 points on a 0.2 m floor and a wall: a surface, as a camera sees it."""
    uv = torch.rand(n, 2, generator=gen) * 0.2 - 0.1
    wall = torch.rand(n, generator=gen) < 0.3
    zeros = torch.zeros(n)
    return torch.where(wall[:, None], torch.stack([uv[:, 0], zeros + 0.1, uv[:, 1] + 0.1], 1),
                       torch.stack([uv[:, 0], uv[:, 1], zeros], 1))


def scene_batch(sizes: tuple[int, ...], seed: int = 0, dtype: torch.dtype = torch.float32):
    gen = torch.Generator().manual_seed(seed)
    clouds = [surface_cloud(gen, n) for n in sizes]
    coords, inverse = sparse_quantize(clouds, VOXEL)
    return SparseTensor(coords, torch.ones(len(coords), 3, dtype=dtype)), inverse


def num_params(model: torch.nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())


def test_output_on_input_sites_for_clouds_of_different_sizes() -> None:
    x, inverse = scene_batch((1500, 900))
    out = ResUNet(TINY)(x)
    assert out.coords is x.coords and out.tensor_stride == 1
    assert out.feats.shape == (x.num_sites, 6) and bool(torch.isfinite(out.feats).all())
    assert len(inverse) == 2400 and int(x.coords[:, 0].max()) == 1


def test_gradient_reaches_every_parameter() -> None:
    x, _ = scene_batch((1200, 700), seed=1)
    model = ResUNet(TINY).train()
    model(x).feats.square().mean().backward()
    for name, p in model.named_parameters():
        assert p.grad is not None and bool(p.grad.abs().sum() > 0), name


@pytest.mark.parametrize("dense_table", [True, False])
def test_forward_ones_equals_forward_of_ones(dense_table, monkeypatch) -> None:
    """The stem as an occupancy matmul: the same features and gradients as the per-offset
    conv on features of ones (float64, so only summation order could differ)."""
    if not dense_table:
        monkeypatch.setattr(sparse_conv, "DENSE_CELLS_PER_SITE", 0)
    x, _ = scene_batch((900, 500), seed=4, dtype=torch.float64)
    model = ResUNet(TINY).double().train()
    reference = model(x).feats
    reference.square().mean().backward()
    grads = {name: p.grad.clone() for name, p in model.named_parameters()}
    model.zero_grad()
    got = model.forward_ones(x.coords.clone()).feats
    got.square().mean().backward()
    torch.testing.assert_close(got, reference, rtol=1e-10, atol=1e-10)
    for name, p in model.named_parameters():
        torch.testing.assert_close(p.grad, grads[name], rtol=1e-9, atol=1e-10, msg=name)


def test_batch_items_do_not_interact() -> None:
    """In eval mode a cloud's features are the same alone and batched with another."""
    both, _ = scene_batch((800, 600), seed=2, dtype=torch.float64)
    first = both.coords[:, 0] == 0
    alone = SparseTensor(both.coords[first], both.feats[first])
    model = ResUNet(TINY).double().eval()
    with torch.no_grad():
        torch.testing.assert_close(model(both).feats[first], model(alone).feats)


def test_more_blocks_per_stage_and_other_stem() -> None:
    config = ResUNetConfig(out_channels=5, planes=(4, 4, 8, 8, 8, 8, 4, 4), init_channels=4,
                           layers=(2, 1, 0, 1, 1, 0, 1, 2), conv1_kernel=3)
    x, _ = scene_batch((500,), seed=3)
    assert ResUNet(config)(x).feats.shape == (x.num_sites, 5)


def test_preset_parameter_counts() -> None:
    paper, cpu = num_params(ResUNet(RESUNET_PAPER)), num_params(ResUNet(RESUNET_CPU))
    assert 13e6 < paper < 16e6  # MinkUNet14D, 512 outputs: ~15 M parameters (docs/CONVENTIONS.md)
    assert 2e6 < cpu < 4e6
    assert RESUNET_PAPER.out_channels == 512
    assert RESUNET_PAPER.planes == (32, 64, 128, 256, 192, 192, 192, 192)


def test_config_and_input_validation() -> None:
    with pytest.raises(ValueError, match="planes must be 8"):
        ResUNetConfig(planes=(32, 64))
    with pytest.raises(ValueError, match="conv1_kernel must be odd"):
        ResUNetConfig(conv1_kernel=4)
    with pytest.raises(ValueError, match="layers"):
        ResUNetConfig(layers=(1, 1, 1, 1, 1, 1, 1, -1))
    x, _ = scene_batch((300,))
    with pytest.raises(ValueError, match="5 channels"):
        ResUNet(ResUNetConfig(in_channels=5, planes=TINY.planes, init_channels=4))(x)

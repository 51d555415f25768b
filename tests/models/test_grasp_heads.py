from __future__ import annotations

import pytest
import torch

from graspd.core.discretisation import (
    NUM_ANGLES,
    NUM_DEPTHS,
    NUM_VIEWS,
    fibonacci_views,
    rotation_from_approach,
)
from graspd.models.grasp_heads import ApproachNet, SWADNet, sample_views


def test_approachnet_inference_takes_the_argmax_view() -> None:
    torch.manual_seed(0)
    net = ApproachNet(seed_dim=32).eval()
    feats = torch.randn(2, 32, 50)
    out = net(feats)
    assert out.view_score.shape == (2, 50, NUM_VIEWS)
    assert torch.equal(out.view_index, out.view_score.argmax(-1))
    want = rotation_from_approach(-fibonacci_views()[out.view_index.numpy()], 0.0)
    torch.testing.assert_close(out.view_rot, torch.from_numpy(want))
    torch.testing.assert_close(out.features, feats + torch.relu(net.conv_residual(feats)))


def test_approachnet_training_samples_deterministically_with_a_generator() -> None:
    torch.manual_seed(0)
    net = ApproachNet(seed_dim=16).train()
    feats = torch.randn(2, 16, 200)
    a = net(feats, generator=torch.Generator().manual_seed(5)).view_index
    b = net(feats, generator=torch.Generator().manual_seed(5)).view_index
    c = net(feats, generator=torch.Generator().manual_seed(6)).view_index
    assert torch.equal(a, b) and not torch.equal(a, c)
    scores = net(feats).view_score
    assert not torch.equal(a, scores.argmax(-1))
    assert not bool((a == scores.argmin(-1)).any())  # the minimum view has weight 0
    net.eval()
    sampled = net(feats, generator=torch.Generator().manual_seed(5), sample=True).view_index
    assert torch.equal(sampled, a)


def test_sample_views_follows_min_max_normalised_scores() -> None:
    scores = torch.tensor([0.0, 1.0, 3.0]).expand(1, 6000, 3)
    idx = sample_views(scores, torch.Generator().manual_seed(0))
    freq = torch.bincount(idx.flatten(), minlength=3).double() / idx.numel()
    assert freq[0] == 0
    assert freq[1] == pytest.approx(0.25, abs=0.02) and freq[2] == pytest.approx(0.75, abs=0.02)
    flat = sample_views(torch.ones(1, 4000, 4), torch.Generator().manual_seed(0))  # all equal -> uniform
    assert torch.bincount(flat.flatten(), minlength=4).min() > 800


def test_swadnet_layout_is_score_then_width_per_angle_and_depth() -> None:
    net = SWADNet(in_dim=8)
    with torch.no_grad():
        net.conv_swad.weight.zero_()
        net.conv_swad.bias.copy_(torch.arange(2 * NUM_ANGLES * NUM_DEPTHS, dtype=torch.float32))
    score, width = net(torch.randn(3, 8, 5))
    assert score.shape == width.shape == (3, 5, NUM_ANGLES, NUM_DEPTHS)
    a, d = 7, 2
    assert torch.all(score[:, :, a, d] == a * NUM_DEPTHS + d)
    assert torch.all(width[:, :, a, d] == NUM_ANGLES * NUM_DEPTHS + a * NUM_DEPTHS + d)


def test_heads_train_end_to_end() -> None:
    approach, swad = ApproachNet(seed_dim=16, num_views=10), SWADNet(in_dim=16, num_angles=3, num_depths=2)
    feats = torch.randn(1, 16, 9, requires_grad=True)
    out = approach(feats)
    score, width = swad(out.features)
    (out.view_score.sum() + score.sum() + width.sum()).backward()
    assert feats.grad is not None and out.view_rot.shape == (1, 9, 3, 3)
    with pytest.raises(ValueError, match="seed_features"):
        approach(torch.randn(1, 8, 9))

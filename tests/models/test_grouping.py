from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from graspd.core.discretisation import fibonacci_views, rotation_from_approach
from graspd.models import native_conv
from graspd.models.config import model_config
from graspd.models.grouping import (
    GROUPING_CONFIGS,
    MRCG_RADII,
    CylinderGrouping,
    GraspGrouping,
    GroupingConfig,
    MultiRadiiCylinderGrouping,
    PassiveAttention,
    cylinder_groups,
    cylinder_query,
    group_points,
    seed_frames,
)


def random_rotations(n: int, seed: int) -> torch.Tensor:
    rng = np.random.default_rng(seed)
    views = fibonacci_views()[rng.integers(0, 300, n)]
    return torch.from_numpy(rotation_from_approach(-views, rng.uniform(0, np.pi, n)))


def naive_cylinder_query(xyz, centers, rot, radius, hmin, hmax, nsample, center_index=None):
    """Reference: pointnet2's loop, one centre and one point at a time."""
    B, M = centers.shape[:2]
    out = np.zeros((B, M, nsample), dtype=np.int64)
    for b in range(B):
        for m in range(M):
            found = []
            for n in range(xyz.shape[1]):
                q = rot[b, m].T @ (xyz[b, n] - centers[b, m])
                if q[1] ** 2 + q[2] ** 2 < radius**2 and hmin < q[0] < hmax:
                    found.append(n)
                    if len(found) == nsample:
                        break
            fill = found[0] if found else (0 if center_index is None else center_index[b, m])
            out[b, m] = found + [fill] * (nsample - len(found))
    return out


@pytest.mark.parametrize(("radius", "nsample"), [(0.05, 8), (0.0125, 4), (0.2, 16)])
def test_cylinder_query_matches_naive_loop(radius: float, nsample: int) -> None:
    g = torch.Generator().manual_seed(int(radius * 1e4) + nsample)
    B, N, M = 2, 120, 25
    xyz = torch.rand(B, N, 3, generator=g, dtype=torch.float64) * 0.15
    centers = xyz[:, :M]
    rot = random_rotations(B * M, nsample).double().view(B, M, 3, 3)
    got = cylinder_query(xyz, centers, rot, radius, -0.02, 0.04, nsample)
    want = naive_cylinder_query(xyz.numpy(), centers.numpy(), rot.numpy(), radius, -0.02, 0.04, nsample)
    np.testing.assert_array_equal(got.numpy(), want)
    sizes = (got != got[..., :1]).sum(-1)
    assert sizes.max() == nsample - 1 or radius < 0.05  # some groups are full, some padded


@pytest.mark.parametrize("native", [True, False])
def test_cylinder_groups_of_every_radius_match_the_naive_loop(native: bool, monkeypatch) -> None:
    """All radii at once (the compiled loop on the CPU in float32, else torch ops): the naive
    loop's members, and their grasp-frame xyz over the radius."""
    if native and not native_conv.available():
        pytest.skip("the native kernel did not build here (no C++ compiler?)")
    if not native:
        monkeypatch.setattr(native_conv, "queries_cylinders", lambda *_: False)
    calls: list[int] = []
    real = native_conv.cylinder_query
    monkeypatch.setattr(native_conv, "cylinder_query", lambda *a: calls.append(1) or real(*a))
    g = torch.Generator().manual_seed(7)
    B, N, M, S = 2, 300, 40, 8
    xyz = torch.rand(B, N, 3, generator=g) * 0.1
    # Seeds among the points but the first empty: its cylinders take the fill.
    centers = torch.cat([torch.full((B, 1, 3), 5.0), xyz[:, 1:M]], dim=1)
    center_index = torch.arange(M).expand(B, M)
    rot = random_rotations(B * M, 3).float().view(B, M, 3, 3)
    groups = cylinder_groups(xyz, centers, rot, MRCG_RADII, -0.02, 0.04, S, center_index)
    assert bool(calls) == native
    for radius, group in zip(MRCG_RADII, groups, strict=True):
        want = naive_cylinder_query(xyz.double().numpy(), centers.double().numpy(), rot.double().numpy(),
                                    radius, -0.02, 0.04, S, center_index.numpy())
        np.testing.assert_array_equal(group.idx.numpy(), want)
        members = torch.gather(xyz[:, None].expand(B, M, N, 3), 2, group.idx[..., None].expand(B, M, S, 3))
        q = torch.einsum("bmkj,bmsk->bmsj", rot, members - centers[:, :, None])
        torch.testing.assert_close(group.xyz, q / radius, rtol=1e-5, atol=1e-5)
    assert (groups[0].idx[:, 0] == 0).all() and (groups[-1].idx != groups[-1].idx[..., :1]).any()


def test_seed_frames_are_the_rotated_differences() -> None:
    xyz, _, rot = _inputs(2, 15, 1, seed=5)
    centers = xyz[:, :6] + 0.01
    f = seed_frames(xyz, centers, rot[:, :6], hmin=-0.02, hmax=0.04)
    q = torch.einsum("bmkj,bmnk->bmnj", rot[:, :6], xyz[:, None] - centers[:, :, None])
    torch.testing.assert_close(torch.stack([f.x, f.y, f.z], -1), q)
    torch.testing.assert_close(f.radial2, q[..., 1] ** 2 + q[..., 2] ** 2)
    assert torch.equal(f.in_height, (q[..., 0] > -0.02) & (q[..., 0] < 0.04))


def test_cylinder_query_empty_groups_get_the_seed_or_zero() -> None:
    xyz = torch.tensor([[[0.0, 0, 0], [1.0, 0, 0], [0.0, 1, 0]]])
    centers = torch.tensor([[[5.0, 5, 5], [0.0, 1, 0]]])
    rot = torch.eye(3).expand(1, 2, 3, 3)
    idx = cylinder_query(xyz, centers, rot, 0.05, -0.02, 0.04, 5, center_index=torch.tensor([[2, 2]]))
    assert idx.tolist() == [[[2] * 5, [2] * 5]]  # first centre empty -> seed; second finds point 2
    assert cylinder_query(xyz, centers, rot, 0.05, nsample=2)[0, 0].tolist() == [0, 0]  # pointnet2: zeros


def test_grouped_xyz_are_rotated_into_the_grasp_frame_and_normalised() -> None:
    g = torch.Generator().manual_seed(3)
    B, M, C, r = 2, 30, 5, 0.05
    xyz = torch.rand(B, M, 3, generator=g) * 0.1
    feats = torch.rand(B, C, M, generator=g)
    rot = random_rotations(B * M, 4).view(B, M, 3, 3)
    idx = cylinder_query(xyz, xyz, rot, r, nsample=6)
    grouped = group_points(seed_frames(xyz, xyz, rot), feats, idx, r)
    assert grouped.shape == (B, 3 + C, M, 6)
    for b, m, s in [(0, 0, 0), (1, 7, 3), (1, 29, 5)]:
        n = idx[b, m, s]
        want = rot[b, m].T @ (xyz[b, n] - xyz[b, m]) / r
        torch.testing.assert_close(grouped[b, :3, m, s], want)
        torch.testing.assert_close(grouped[b, 3:, m, s], feats[b, :, n])
        assert bool((grouped[b, :3, m, s].abs() <= torch.tensor([0.04 / r, 1, 1])).all())


def _inputs(B: int, M: int, C: int, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    xyz = torch.rand(B, M, 3, generator=g) * 0.2
    feats = torch.randn(B, C, M, generator=g, requires_grad=True)
    return xyz, feats, random_rotations(B * M, seed).view(B, M, 3, 3)


@pytest.mark.parametrize(("name", "out_dim"), [("gsnet", 256), ("erf", 512), ("erf-no-pa", 512),
                                               ("erf-no-mrcg", 256), ("erf-cpu", 256)])
def test_grouping_family_shapes_and_gradients(name: str, out_dim: int) -> None:
    config = replace(model_config(name).grouping, seed_dim=16)
    module = GraspGrouping(config)
    xyz, feats, rot = _inputs(2, 40, 16)
    out = module(xyz, feats, rot)
    assert out.shape == (2, out_dim, 40) and config.out_dim == out_dim
    out.square().mean().backward()
    assert feats.grad is not None and feats.grad.abs().sum() > 0
    for pname, p in module.named_parameters():
        assert p.grad is not None, pname
    assert (module.attention is not None) == config.use_pa


def test_paper_configs() -> None:
    assert GROUPING_CONFIGS["gsnet"].radii == (0.05,) and GROUPING_CONFIGS["gsnet"].nsample == 16
    erf = GROUPING_CONFIGS["erf"]
    assert erf.radii == MRCG_RADII and erf.concat_dim == 1024 and erf.out_dim == 512 and erf.use_pa
    assert GROUPING_CONFIGS["erf-no-pa"] == replace(erf, use_pa=False)


def test_baseline_is_cylinder_grouping_and_mrcg_concatenates_every_radius() -> None:
    config = replace(GROUPING_CONFIGS["gsnet"], seed_dim=8, nsample=4)
    torch.manual_seed(0)
    family = GraspGrouping(config).eval()
    assert isinstance(family.grouping, CylinderGrouping)
    xyz, feats, rot = _inputs(1, 20, 8)
    torch.testing.assert_close(family(xyz, feats, rot), family.grouping(xyz, feats, rot))

    mr = MultiRadiiCylinderGrouping(replace(GROUPING_CONFIGS["erf-no-pa"], seed_dim=8, nsample=4)).eval()
    groups = cylinder_groups(xyz, xyz, rot, MRCG_RADII, -0.02, 0.04, 4, torch.arange(20)[None])
    parts = [g.pooled(group, feats) for g, group in zip(mr.groups, groups, strict=True)]
    assert [g.radius for g in mr.groups] == list(MRCG_RADII)
    torch.testing.assert_close(mr(xyz, feats, rot), mr.fuse(torch.cat(parts, 1)))
    torch.testing.assert_close(parts[-1], CylinderGrouping(mr.config, 0.05, mr.groups[-1].mlp).eval().pooled(
        groups[-1], feats))


@pytest.mark.parametrize("train", [False, True])
def test_cylinder_grouping_equals_mlp_over_the_grouped_points(train: bool) -> None:
    """The first-layer projection before the gather is exact: compare with the plain pipeline."""
    torch.manual_seed(1)
    module = CylinderGrouping(replace(GROUPING_CONFIGS["gsnet"], seed_dim=12, nsample=5)).train(train)
    xyz, feats, rot = _inputs(2, 30, 12, seed=4)
    idx = cylinder_query(xyz, xyz, rot, 0.05, nsample=5, center_index=torch.arange(30).expand(2, 30))
    grouped = group_points(seed_frames(xyz, xyz, rot), feats, idx, 0.05)  # (B, 3 + C, M, S)
    want = module.mlp(grouped.permute(0, 2, 3, 1)).amax(dim=2).transpose(1, 2)
    torch.testing.assert_close(module(xyz, feats, rot), want, rtol=1e-5, atol=1e-5)


def test_share_mlp_uses_one_group_mlp() -> None:
    base = replace(GROUPING_CONFIGS["erf-no-pa"], seed_dim=8)
    per_radius = sum(p.numel() for p in MultiRadiiCylinderGrouping(base).parameters())
    shared_module = MultiRadiiCylinderGrouping(replace(base, share_mlp=True))
    shared = sum(p.numel() for p in shared_module.parameters())
    group = sum(p.numel() for p in shared_module.groups[0].mlp.parameters())
    assert per_radius - shared == 3 * group
    assert all(g.mlp is shared_module.groups[0].mlp for g in shared_module.groups)


@pytest.mark.parametrize("residual", [True, False])
def test_passive_attention_gates_from_the_seed_features(residual: bool) -> None:
    pa = PassiveAttention(seed_dim=6, channels=10, hidden=12, residual=residual).eval()
    fused, seeds = torch.randn(2, 10, 7), torch.randn(2, 6, 7)
    gate = torch.sigmoid(pa.gate(seeds))
    want = fused * (1 + gate) if residual else fused * gate
    torch.testing.assert_close(pa(fused, seeds), want)


def test_config_validation_names_the_bad_value() -> None:
    with pytest.raises(ValueError, match="fuse_widths"):
        GroupingConfig(radii=MRCG_RADII)
    with pytest.raises(ValueError, match="increasing"):
        GroupingConfig(radii=(0.05, 0.01), fuse_widths=(8,))
    with pytest.raises(ValueError, match="nsample"):
        GroupingConfig(nsample=0)
    with pytest.raises(ValueError, match="hmin"):
        GroupingConfig(hmin=0.1)
    with pytest.raises(ValueError, match="radius"):
        CylinderGrouping(GROUPING_CONFIGS["erf"])
    with pytest.raises(ValueError, match="seed features"):
        GraspGrouping(replace(GROUPING_CONFIGS["gsnet"], seed_dim=8))(*_inputs(1, 5, 4))

from __future__ import annotations

import numpy as np
import pytest
import torch

from graspd.models.sampling import (
    _fps_from,
    balanced_sample,
    balanced_sample_batch,
    farthest_point_sample,
    graspable_mask,
    object_quotas,
)


def naive_fps(xyz: np.ndarray, m: int, mask: np.ndarray) -> list[int]:
    """Reference: greedy FPS over the candidates, first candidate first, ties -> lowest index."""
    candidates = np.flatnonzero(mask)
    picked = [int(candidates[0])]
    while len(picked) < min(m, len(candidates)):
        d = np.min([((xyz[candidates] - xyz[p]) ** 2).sum(1) for p in picked], axis=0)
        d[np.isin(candidates, picked)] = -1
        picked.append(int(candidates[np.argmax(d)]))
    return [picked[j % len(picked)] for j in range(m)]


@pytest.mark.parametrize(("B", "N", "m"), [(1, 10, 10), (3, 200, 32), (2, 500, 64)])
def test_fps_matches_naive_reference(B: int, N: int, m: int) -> None:
    g = torch.Generator().manual_seed(B * N + m)
    xyz = torch.rand(B, N, 3, generator=g, dtype=torch.float64)
    mask = torch.rand(B, N, generator=g) < 0.7
    out = farthest_point_sample(xyz, m, mask)
    assert out.shape == (B, m) and out.dtype == torch.int64
    for b in range(B):
        assert out[b].tolist() == naive_fps(xyz[b].numpy(), m, mask[b].numpy())
    unmasked = farthest_point_sample(xyz, m)
    for b in range(B):
        assert unmasked[b].tolist() == naive_fps(xyz[b].numpy(), m, np.ones(N, dtype=bool))


@pytest.mark.parametrize(("n", "m"), [(60, 20), (60, 60), (200, 150)])
def test_fps_ties_and_coincident_points_follow_the_reference(n: int, m: int) -> None:
    # A 4^3 grid: equal distances everywhere, and past 64 picks only coincident points remain.
    xyz = torch.randint(0, 4, (1, n, 3), generator=torch.Generator().manual_seed(n + m)).float()
    assert farthest_point_sample(xyz, m)[0].tolist() == naive_fps(xyz[0].numpy(), m, np.ones(n, dtype=bool))


def test_gbs_continuation_from_anchors_follows_the_reference() -> None:
    g = torch.Generator().manual_seed(3)
    xyz = torch.randint(0, 5, (80, 3), generator=g).float()
    anchors, candidates = xyz[:5], torch.arange(5, 80)
    got = _fps_from(xyz, candidates, 40, anchors).tolist()
    picked, expected = [int(i) for i in range(5)], []
    for _ in range(40):  # the rule by hand: farthest from everything picked, ties -> lowest index
        d = ((xyz[candidates, None] - xyz[picked][None]) ** 2).sum(-1).amin(1)
        d[torch.isin(candidates, torch.tensor(picked))] = -1
        best = int(candidates[int(d.argmax())])
        picked.append(best)
        expected.append(best)
    assert got == expected


def test_fps_starts_at_first_valid_and_never_picks_masked_points() -> None:
    xyz = torch.rand(2, 50, 3, generator=torch.Generator().manual_seed(1))
    mask = torch.zeros(2, 50, dtype=torch.bool)
    mask[0, 7:] = True
    mask[1, ::5] = True
    out = farthest_point_sample(xyz, 8, mask)
    assert out[0, 0] == 7 and out[1, 0] == 0
    assert bool(mask.gather(1, out).all())


def test_fps_with_fewer_valid_points_repeats_them_cyclically() -> None:
    xyz = torch.rand(2, 30, 3, generator=torch.Generator().manual_seed(2))
    mask = torch.zeros(2, 30, dtype=torch.bool)
    mask[0, [3, 9, 20]] = True
    mask[1, :] = True
    out = farthest_point_sample(xyz, 8, mask)
    first = out[0, :3].tolist()
    assert sorted(first) == [3, 9, 20]
    assert out[0].tolist() == [first[j % 3] for j in range(8)]
    assert len(set(out[1].tolist())) == 8


def test_fps_distinct_even_with_duplicate_points() -> None:
    xyz = torch.zeros(1, 6, 3)
    xyz[0, 3:] = 1.0  # two clusters of three coincident points
    out = farthest_point_sample(xyz, 6)
    assert sorted(out[0].tolist()) == list(range(6))


def test_fps_rejects_items_without_candidates() -> None:
    mask = torch.ones(2, 5, dtype=torch.bool)
    mask[1] = False
    with pytest.raises(ValueError, match="candidate"):
        farthest_point_sample(torch.rand(2, 5, 3), 3, mask)


def test_graspable_mask_needs_object_and_graspness() -> None:
    logits = torch.tensor([[[0.0, 1.0, 1.0, 2.0], [1.0, 0.0, 1.0, 3.0]]])  # argmax: 1, 0, 0 (tie), 1
    graspness = torch.tensor([[0.5, 0.5, 0.5, 0.1]])
    assert graspable_mask(logits, graspness).tolist() == [[True, False, False, False]]
    assert graspable_mask(logits, graspness, threshold=0.05).tolist() == [[True, False, False, True]]


def _scene(counts: list[tuple[int, int]], background: int = 20, seed: int = 0):
    """Objects with (points, graspable points), ids 1.., plus graspable background points."""
    g = torch.Generator().manual_seed(seed)
    xyz, grasp, inst = [], [], []
    for obj, (n, n_g) in enumerate(counts, start=1):
        xyz.append(torch.rand(n, 3, generator=g) * 0.05 + obj)
        grasp.append(torch.arange(n) < n_g)
        inst.append(torch.full((n,), obj))
    xyz.append(torch.rand(background, 3, generator=g) * 3)
    grasp.append(torch.ones(background, dtype=torch.bool))
    inst.append(torch.zeros(background, dtype=torch.int64))
    perm = torch.randperm(sum(len(x) for x in xyz), generator=g)  # interleave objects in index order
    return torch.cat(xyz)[perm], torch.cat(grasp)[perm], torch.cat(inst)[perm]


def _counts(idx: torch.Tensor, graspable: torch.Tensor, instance: torch.Tensor) -> dict[int, tuple[int, int]]:
    out = {}
    for obj in instance.unique().tolist():
        on = instance[idx] == obj
        out[obj] = (int(on.sum()), int((on & graspable[idx]).sum()))
    return out


def test_object_quotas_split_the_remainder_to_the_first_objects() -> None:
    assert object_quotas(3, 30) == [10, 10, 10]
    assert object_quotas(3, 32) == [11, 11, 10]
    assert object_quotas(4, 2) == [1, 1, 0, 0]


def test_gbs_algorithm_1_cases() -> None:
    # object 1: no graspable point; 2: fewer graspable than N_ps; 3: more.
    xyz, graspable, instance = _scene([(50, 0), (40, 4), (100, 60)])
    idx = balanced_sample(xyz, graspable, instance, 30)
    assert idx.shape == (30,) and idx.dtype == torch.int64
    assert len(set(idx.tolist())) == 30
    # (seeds, graspable seeds) per instance; background (0) gets none.
    assert _counts(idx, graspable, instance) == {0: (0, 0), 1: (10, 0), 2: (10, 4), 3: (10, 10)}
    # Case 2 takes every graspable point of the object.
    obj2_graspable = set(torch.nonzero((instance == 2) & graspable).squeeze(1).tolist())
    assert obj2_graspable <= set(idx.tolist())


def test_gbs_remainder_and_order() -> None:
    xyz, graspable, instance = _scene([(50, 0), (40, 4), (100, 60)])
    idx = balanced_sample(xyz, graspable, instance, 32)
    assert _counts(idx, graspable, instance) == {0: (0, 0), 1: (11, 0), 2: (11, 4), 3: (10, 10)}
    assert instance[idx].tolist() == [1] * 11 + [2] * 11 + [3] * 10  # objects in id order


def test_gbs_supplement_continues_fps_from_the_graspable_points() -> None:
    xyz, graspable, instance = _scene([(40, 4)], background=0)
    idx = balanced_sample(xyz, graspable, instance, 6)
    good = torch.nonzero(graspable).squeeze(1)
    assert set(idx[:4].tolist()) == set(good.tolist())
    others = torch.nonzero(~graspable).squeeze(1)
    d = torch.cdist(xyz[others], xyz[good]).amin(1)
    assert idx[4] == others[d.argmax()]


def test_gbs_fills_small_objects_with_graspable_points() -> None:
    # object 2 has only 3 points for a quota of 10: 7 seeds come from FPS over graspable points.
    xyz, graspable, instance = _scene([(50, 30), (3, 1)], background=20)
    idx = balanced_sample(xyz, graspable, instance, 20)
    counts = _counts(idx, graspable, instance)
    assert counts[2] == (3, 1)
    assert len(set(idx.tolist())) == 20
    assert bool(graspable[idx[13:]].all())  # the fill is graspable (object 1's or the background's)
    assert counts[1][0] + counts[0][0] == 17


def test_gbs_without_objects_is_fps_over_graspable_points() -> None:
    xyz, graspable, instance = _scene([], background=40)
    graspable[::2] = False
    idx = balanced_sample(xyz, graspable, instance, 10)
    expected = farthest_point_sample(xyz[None], 10, graspable[None])[0]
    # Same set and spread; the fill anchors on nothing, so it starts at the first graspable point.
    assert idx.tolist() == expected.tolist()


def test_gbs_with_fewer_points_than_seeds_repeats_and_ignores_padding() -> None:
    xyz, graspable, instance = _scene([(3, 1)], background=2)
    instance[0] = -1
    idx = balanced_sample(xyz, graspable, instance, 12)
    assert 0 not in idx.tolist()
    distinct = idx[:4].tolist()
    assert len(set(distinct)) == 4 and idx.tolist() == [distinct[j % 4] for j in range(12)]


def test_gbs_batch() -> None:
    scenes = [_scene([(30, 5), (30, 0)], seed=s) for s in range(2)]
    xyz, graspable, instance = (torch.stack(parts) for parts in zip(*scenes, strict=True))
    out = balanced_sample_batch(xyz, graspable, instance, 16)
    assert out.shape == (2, 16)
    for b in range(2):
        assert out[b].tolist() == balanced_sample(xyz[b], graspable[b], instance[b], 16).tolist()

"""GSNet's targets on a hand-made label table: what each seed is trained towards."""

import math

import torch

from graspd.datasets.samples import good_grasp_counts
from graspd.labels.force_closure import MU_LABEL
from graspd.models.network import NetworkOutput
from graspd.training.losses import MU_MAX, MU_MIN, WIDTH_QUANTUM, grasp_targets

V, A, D = 300, 12, 4


def _code(mu: float) -> int:
    return MU_LABEL.index(mu) + 1  # label code c > 0: force closure from friction MU_LABEL[c - 1]


def _score(mu: float) -> float:
    return math.log(MU_MAX / mu) / math.log(MU_MAX / MU_MIN)


def _output(seed_index: list[list[int]], view_index: list[list[int]]) -> NetworkOutput:
    b, m = len(seed_index), len(seed_index[0])
    zeros = torch.zeros(b, m, A, D)
    return NetworkOutput(objectness_logits=torch.zeros(b, 2, 4), graspness=torch.zeros(b, 4),
                         seed_index=torch.tensor(seed_index), seed_xyz=torch.zeros(b, m, 3),
                         view_score=torch.zeros(b, m, V), view_index=torch.tensor(view_index),
                         score=zeros, width=zeros)


def _good(mu: torch.Tensor) -> torch.Tensor:
    return torch.from_numpy(good_grasp_counts(mu.numpy()))


def _labels() -> tuple[torch.Tensor, torch.Tensor]:
    mu = torch.zeros(3, V, A, D, dtype=torch.uint8)
    width = torch.zeros(3, V, A, D, dtype=torch.uint8)
    mu[0, 7] = _code(0.2)  # row 0, view 7: every bin closes at mu 0.2
    mu[0, 9, :6] = _code(0.6)  # view 9: half the bins at mu 0.6, the view target's limit
    mu[0, 11] = _code(0.7)  # views 11 and 12: above the limit, not good views
    mu[0, 12] = _code(0.8)
    width[0, 7] = 10
    mu[1, 3] = _code(1.0)  # row 1: one view, closing only at mu 1.0
    width[1, 3] = 20
    mu[2] = 1  # row 2: labels everywhere, but no point refers to it
    return mu, width


def test_targets_follow_the_label_row_of_each_seed_point():
    mu, width = _labels()
    # two clouds; their points map to label rows 1 / 0 / none / none and 0 / none / 1 / none
    batch = {"label_index": torch.tensor([[1, 0, -1, -1], [0, -1, 1, -1]]),
             "label_mu": mu, "label_width": width, "label_good": _good(mu)}
    out = _output(seed_index=[[1, 2, 0], [2, 0, 1]], view_index=[[7, 7, 3], [3, 9, 0]])

    targets = grasp_targets(out, batch)

    assert targets.has_label.tolist() == [[True, False, True], [True, True, False]]
    for b, m in ((0, 0), (1, 1)):  # the seeds on label row 0
        view = targets.view[b, m]
        assert view[7] == 1.0 and view[9] == 0.5 and view[11] == 0 and view[12] == 0 and view.sum() == 1.5
    for b, m in ((0, 2), (1, 0)):  # the seeds on label row 1: no good view (mu 1.0 > 0.6) at all
        assert torch.all(targets.view[b, m] == 0)
    for b, m in ((0, 1), (1, 2)):  # seeds off every object: all-zero targets
        assert torch.all(targets.view[b, m] == 0) and torch.all(targets.score[b, m] == 0)
    assert torch.allclose(targets.score[0, 0], torch.full((A, D), _score(0.2)))  # row 0 at view 7
    assert torch.allclose(targets.width[0, 0], torch.full((A, D), 10 * WIDTH_QUANTUM))
    assert torch.allclose(targets.score[0, 2], torch.full((A, D), _score(1.0)))  # row 1 at view 3
    assert torch.allclose(targets.width[1, 0], torch.full((A, D), 20 * WIDTH_QUANTUM))
    at_9 = targets.score[1, 1]  # row 0 at view 9
    assert torch.all(at_9[:6] > 0) and torch.all(at_9[6:] == 0)


def test_score_target_is_taken_at_the_view_the_network_chose():
    mu = torch.zeros(1, V, A, D, dtype=torch.uint8)
    mu[0, 11, 3, 2] = _code(0.8)
    batch = {"label_index": torch.tensor([[0]]), "label_mu": mu, "label_good": _good(mu),
             "label_width": torch.zeros(1, V, A, D, dtype=torch.uint8)}
    at_11 = grasp_targets(_output([[0]], [[11]]), batch).score[0, 0]
    at_7 = grasp_targets(_output([[0]], [[7]]), batch).score[0, 0]
    assert math.isclose(at_11[3, 2], _score(0.8), rel_tol=1e-6) and at_11.count_nonzero() == 1
    assert at_7.count_nonzero() == 0

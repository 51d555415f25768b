"""GSNet's targets on a hand-made label table: what each seed is trained towards."""

import math

import torch

from graspd.models.network import NetworkOutput
from graspd.training.force_closure import MU_LABEL
from graspd.training.losses import MU_MAX, MU_MIN, WIDTH_QUANTUM, grasp_targets

V, A, D = 300, 12, 4


def _output(seed_index: list[int], view_index: list[int]) -> NetworkOutput:
    m = len(seed_index)
    zeros = torch.zeros(1, m, A, D)
    return NetworkOutput(objectness_logits=torch.zeros(1, 2, 3), graspness=torch.zeros(1, 3),
                         seed_index=torch.tensor([seed_index]), seed_xyz=torch.zeros(1, m, 3),
                         view_score=torch.zeros(1, m, V), view_index=torch.tensor([view_index]),
                         score=zeros, width=zeros)


def test_targets_follow_the_label_row_of_each_seed_point():
    mu = torch.zeros(2, V, A, D, dtype=torch.uint8)  # code c > 0: force closure from MU_LABEL[c - 1]
    width = torch.zeros(2, V, A, D, dtype=torch.uint8)
    mu[0, 7] = MU_LABEL.index(0.2) + 1  # view 7 of label row 0: every bin closes at mu 0.2
    mu[0, 9, :6] = MU_LABEL.index(0.6) + 1  # view 9: half the bins at mu 0.6 (still a good view)
    mu[0, 11] = MU_LABEL.index(0.8) + 1  # view 11: mu 0.8 is above the view target's 0.6
    width[0, 7] = 10
    mu[1] = 1  # row 1 has labels everywhere, but no seed point refers to it
    batch = {"label_index": torch.tensor([[0, -1, 1]]), "label_mu": mu, "label_width": width}

    targets = grasp_targets(_output(seed_index=[0, 1], view_index=[7, 11]), batch)

    assert targets.has_label.tolist() == [[True, False]]
    view = targets.view[0, 0]
    assert view[7] == 1.0 and view[9] == 0.5 and view[11] == 0.0 and view.sum() == 1.5
    assert torch.all(targets.view[0, 1] == 0)  # a seed off every object: all-zero targets
    score_02 = math.log(MU_MAX / 0.2) / math.log(MU_MAX / MU_MIN)
    assert torch.allclose(targets.score[0, 0], torch.full((A, D), score_02))
    assert torch.all(targets.score[0, 1] == 0)
    assert torch.allclose(targets.width[0, 0], torch.full((A, D), 10 * WIDTH_QUANTUM))


def test_score_target_is_taken_at_the_view_the_network_chose():
    mu = torch.zeros(1, V, A, D, dtype=torch.uint8)
    mu[0, 11, 3, 2] = MU_LABEL.index(0.8) + 1
    batch = {"label_index": torch.tensor([[0]]), "label_mu": mu,
             "label_width": torch.zeros(1, V, A, D, dtype=torch.uint8)}
    at_11 = grasp_targets(_output([0], [11]), batch).score[0, 0]
    at_7 = grasp_targets(_output([0], [7]), batch).score[0, 0]
    assert math.isclose(at_11[3, 2], math.log(MU_MAX / 0.8) / math.log(MU_MAX / MU_MIN), rel_tol=1e-6)
    assert at_11.count_nonzero() == 1
    assert at_7.count_nonzero() == 0

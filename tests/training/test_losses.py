"""GSNet's targets on a hand-made label table: what each seed is trained towards; the
scale-balanced seed weights of the score and width terms."""

import math
from itertools import pairwise

import torch

from graspd.datasets.samples import good_grasp_counts
from graspd.labels.force_closure import MU_LABEL
from graspd.models.network import NetworkOutput
from graspd.training.grasp_training import SCALE_PRIOR_FRAMES, prior_frames
from graspd.training.losses import (
    MU_MAX,
    MU_MIN,
    WIDTH_QUANTUM,
    GraspTargets,
    class_weights,
    data_class_counts,
    grasp_losses,
    grasp_targets,
    scale_balance_weights,
)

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


def _targets(best_widths: list[float | None]) -> GraspTargets:
    """One cloud, a seed per entry: its best grasp (score 0.9) that wide, beside a wide weaker one
    (score 0.3, 0.09 m); None: a seed without any grasp at its view."""
    m = len(best_widths)
    score, width = torch.zeros(1, m, A, D), torch.zeros(1, m, A, D)
    for i, w in enumerate(best_widths):
        if w is not None:
            score[0, i, 2, 1], width[0, i, 2, 1] = 0.9, w
            score[0, i, 5, 0], width[0, i, 5, 0] = 0.3, 0.09
    return GraspTargets(view=torch.zeros(1, m, V), score=score, width=width,
                        has_label=torch.ones(1, m, dtype=torch.bool))


def test_scale_balance_weighs_each_width_class_by_its_rarity_in_the_batch():
    # best grasps: 1 small, 2 medium, 4 large; one seed has none. Classed by the reported width
    # (label x WIDTH_MARGIN, as AP_S): a 0.035 m label is a 0.042 m grasp, medium; 0.06 m large
    weights = scale_balance_weights(_targets([0.02, 0.035, 0.05, 0.06, 0.08, 0.1, 0.12, None]))[0]
    small, medium, large = 1 - math.log(1 / 4), 1 - math.log(2 / 4), 1.0
    expected = torch.tensor([small, medium, medium, large, large, large, large])
    expected /= expected.mean()  # mean 1 over the seeds with a grasp
    torch.testing.assert_close(weights[:7], expected)
    assert weights[7] == 1.0
    # one class only: every weight 1, as without balancing
    assert torch.all(scale_balance_weights(_targets([0.1, 0.08, None])) == 1.0)


def test_scale_balance_classes_a_seed_by_its_narrowest_best_grasp():
    targets = _targets([0.1, 0.1, 0.1, 0.1])
    targets.score[0, 0, 7, 3], targets.width[0, 0, 7, 3] = 0.9, 0.02  # ties the 0.1 m best bin
    weights = scale_balance_weights(targets)[0]
    assert weights[0] > 1.0 and torch.all(weights[1:] < 1.0)  # the one small seed is the rare class


def test_fixed_class_weights_replace_the_batch_counts():
    targets = _targets([0.02, 0.05, 0.1, 0.12, None])  # the batch: 1 small, 1 medium, 2 large
    counts = torch.tensor([10, 100, 1000])  # a data set's: small 100 times rarer than large
    weights = scale_balance_weights(targets, class_weights(counts))[0]
    expected = torch.tensor([1 - math.log(0.01), 1 - math.log(0.1), 1.0, 1.0])
    torch.testing.assert_close(weights[:4], expected / expected.mean())
    assert weights[4] == 1.0
    assert not torch.allclose(weights, scale_balance_weights(targets)[0])  # the batch's own counts differ


def test_data_class_counts_class_each_labelled_point_at_its_best_view():
    mu, width = torch.zeros(3, V, A, D, dtype=torch.uint8), torch.zeros(3, V, A, D, dtype=torch.uint8)
    mu[0, 7], width[0, 7] = _code(0.2), round(0.02 / WIDTH_QUANTUM)  # row 0: small at its best view 7,
    mu[0, 9, 0, 0], width[0, 9, 0, 0] = _code(0.2), round(0.1 / WIDTH_QUANTUM)  # large at a worse view
    mu[1, 3], width[1, 3] = _code(0.4), round(0.05 / WIDTH_QUANTUM)  # row 1: medium
    mu[2, 5], width[2, 5] = _code(1.0), round(0.02 / WIDTH_QUANTUM)  # row 2: no good view, not counted
    sample = {"label_index": torch.tensor([0, 0, 1, 2, -1]), "label_mu": mu, "label_width": width,
              "label_good": _good(mu)}
    sample = {k: v.numpy() for k, v in sample.items()}
    assert data_class_counts([sample, sample]).tolist() == [4, 2, 0]  # per point, over both samples


def _loss_batch() -> tuple[NetworkOutput, dict[str, torch.Tensor]]:
    """Two seeds on label rows 0 (best grasp 0.02 m wide) and 1 (0.1 m) and one large one, all at view 0;
    the network predicts zeros, so every term's error is its target."""
    mu, width = torch.zeros(2, V, A, D, dtype=torch.uint8), torch.zeros(2, V, A, D, dtype=torch.uint8)
    mu[:, 0, 0, 0] = _code(0.2)
    width[0, 0, 0, 0], width[1, 0, 0, 0] = round(0.02 / WIDTH_QUANTUM), round(0.1 / WIDTH_QUANTUM)
    batch = {"label_index": torch.tensor([[0, 1, 1, -1]]), "label_mu": mu, "label_width": width,
             "label_good": _good(mu), "objectness": torch.tensor([[1, 1, 1, 0]]),
             "graspness": torch.zeros(1, 4)}
    return _output([[0, 1, 2]], [[0, 0, 0]]), batch


def test_scale_balanced_loss_moves_weight_to_the_rare_narrow_grasp():
    out, batch = _loss_batch()
    plain, balanced = grasp_losses(out, batch), grasp_losses(out, batch, scale_balanced=True)
    for name in ("objectness", "graspness", "view"):  # untouched terms
        assert balanced[name] == plain[name]
    # the plain width term is the mean of the three grasps' errors (x 10 in the loss: WIDTH_LABEL_SCALE)
    w_small, w_large = 1 - math.log(1 / 2), 1.0
    norm = (w_small + 2 * w_large) / 3
    x = torch.tensor([round(0.02 / WIDTH_QUANTUM), *[round(0.1 / WIDTH_QUANTUM)] * 2]) * WIDTH_QUANTUM * 10
    errors = torch.where(x < 1, 0.5 * x**2, x - 0.5)  # smooth L1, beta 1
    torch.testing.assert_close(plain["width"], 10 * errors.mean())
    expected = 10 * (errors * torch.tensor([w_small, w_large, w_large]) / norm).sum() / 3
    torch.testing.assert_close(balanced["width"], expected)
    # the score term: the same error per seed, so weights of mean 1 leave it unchanged
    torch.testing.assert_close(balanced["score"], plain["score"])
    # fixed class weights replace the batch's: equal ones give the plain terms back
    even = grasp_losses(out, batch, scale_balanced=True, class_weight=torch.ones(3))
    torch.testing.assert_close(even["width"], plain["width"])


def test_prior_frames_spread_over_the_data():
    assert prior_frames(1) == [0] and prior_frames(10) == list(range(10))
    frames = prior_frames(2048)
    assert len(frames) == SCALE_PRIOR_FRAMES and frames[0] == 0 and frames[-1] == 2047
    assert len(set(frames)) == len(frames) and max(b - a for a, b in pairwise(frames)) <= 33

"""Eval-mode BatchNorm folded into the linear map before it.

In eval mode a BatchNorm is the per-channel affine map y = x * scale + shift, so a linear
layer (a conv, a matmul) followed by it is one linear layer with its output channels scaled
and a bias: one pass over the features fewer (docs/results/journal "Ninth pass"). In training
mode it normalises by the batch's statistics and cannot fold.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn


def folds(norm: nn.modules.batchnorm._BatchNorm) -> bool:
    """Whether ``norm`` is an affine map now: eval mode with running statistics."""
    return not norm.training and norm.running_mean is not None and norm.running_var is not None


def fold_batch_norm(weight: Tensor, bias: Tensor | None, norm: nn.modules.batchnorm._BatchNorm,
                    axis: int = -1) -> tuple[Tensor, Tensor]:
    """The weight and bias of the layer followed by the norm, for a norm that ``folds``.

    weight: its axis ``axis`` the norm's C channels (the last for the sparse conv's (K, Cin,
    Cout), 0 for nn.Linear's (out, in)); bias: (C,) or None.
    """
    if not folds(norm):
        raise ValueError("fold_batch_norm needs a BatchNorm in eval mode with running statistics")
    scale = torch.rsqrt(norm.running_var + norm.eps)
    if norm.weight is not None:
        scale = scale * norm.weight
    shift = -norm.running_mean * scale
    if norm.bias is not None:
        shift = shift + norm.bias
    if bias is not None:
        shift = shift + bias * scale
    shape = [1] * weight.ndim
    shape[axis] = -1
    return weight * scale.view(shape), shift


_Norm = nn.modules.batchnorm._BatchNorm


class FoldCache:
    """One layer's weight and bias with the norm after it folded in where it ``folds``, and
    the norm still to apply (None once folded): ``fold_batch_norm``, recomputed only when one
    of its tensors changed; a fold is ~40 us of small ops, 1.3 ms over the backbone's 32
    layers at every detection.

    The tensors are held and compared by identity and version (an optimizer step,
    ``load_state_dict`` and ``.to()`` each change one). With autograd recording, the fold is
    recomputed: its graph belongs to that forward.
    """

    def __init__(self) -> None:
        self._tensors: tuple[Tensor | None, ...] = ()
        self._versions: tuple[int, ...] = ()
        self._value: tuple[Tensor, Tensor, None] | None = None

    def __call__(self, weight: Tensor, bias: Tensor | None, norm: _Norm | None,
                 axis: int = -1) -> tuple[Tensor, Tensor | None, _Norm | None]:
        """weight: its axis ``axis`` the norm's channels (``fold_batch_norm``); norm: None for
        a layer without one."""
        if norm is None or not folds(norm):
            return weight, bias, norm
        if torch.is_grad_enabled():
            return (*fold_batch_norm(weight, bias, norm, axis), None)
        tensors = (weight, bias, norm.weight, norm.bias, norm.running_mean, norm.running_var)
        versions = (*(-1 if t is None else t._version for t in tensors), hash(norm.eps))
        same = len(tensors) == len(self._tensors) and all(
            a is b for a, b in zip(tensors, self._tensors, strict=True))
        if self._value is None or not same or versions != self._versions:
            self._tensors, self._versions = tensors, versions
            self._value = (*fold_batch_norm(weight, bias, norm, axis), None)
        return self._value

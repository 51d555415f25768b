"""Sparse 3D ResUNet backbone (MinkUNet layout): per-voxel features for the grasp heads.

Layout (MinkowskiEngine's MinkUNetBase, docs/CONVENTIONS.md "Network"): a kernel-5 stem at stride 1;
four encoder stages, each a kernel-2 stride-2 conv + BN + ReLU then residual blocks, down to
tensor_stride 16; four decoder stages, each a kernel-2 transposed conv onto the encoder's
finer sites + BN + ReLU, concatenation with that encoder's features (the stem's at stride 1)
and residual blocks; a final 1x1 conv with bias to out_channels.
"""

from __future__ import annotations

from dataclasses import dataclass

from torch import Tensor, nn

from graspd.models.sparse_conv import (
    SparseBatchNorm,
    SparseConv3d,
    SparseReLU,
    SparseTensor,
    ones_input_conv,
    sparse_cat,
)

NUM_STAGES = 8  # 4 encoder + 4 decoder stages (MinkUNet)


@dataclass(frozen=True)
class ResUNetConfig:
    """Sizes of a MinkUNet-style ResUNet; defaults are MinkUNet14's.

    planes: output channels of the 8 stages (4 encoder, 4 decoder); layers: BasicBlocks per
    stage; init_channels: the stem's output (MinkowskiEngine's INIT_DIM).
    """

    in_channels: int = 3
    out_channels: int = 512
    planes: tuple[int, ...] = (32, 64, 128, 256, 256, 128, 96, 96)
    layers: tuple[int, ...] = (1, 1, 1, 1, 1, 1, 1, 1)
    init_channels: int = 32
    conv1_kernel: int = 5

    def __post_init__(self) -> None:
        for name in ("in_channels", "out_channels", "init_channels"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if len(self.planes) != NUM_STAGES or min(self.planes) < 1:
            raise ValueError(f"planes must be {NUM_STAGES} positive ints, got {self.planes}")
        if len(self.layers) != NUM_STAGES or min(self.layers) < 0:
            raise ValueError(f"layers must be {NUM_STAGES} ints >= 0, got {self.layers}")
        if self.conv1_kernel < 1 or self.conv1_kernel % 2 == 0:
            raise ValueError(f"conv1_kernel must be odd and >= 1, got {self.conv1_kernel}")

    @classmethod
    def from_dict(cls, values: dict) -> ResUNetConfig:
        """Inverse of dataclasses.asdict, also after JSON (lists back to tuples)."""
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in values.items()})


# GSNet's backbone: MinkUNet14D with 512-d point features (docs/CONVENTIONS.md "Network").
RESUNET_PAPER = ResUNetConfig(out_channels=512, planes=(32, 64, 128, 256, 192, 192, 192, 192))
# A quarter of the channels of MinkUNet14 for 2-core CPU serving and training.
RESUNET_CPU = ResUNetConfig(out_channels=256, planes=(16, 32, 64, 128, 128, 64, 48, 48), init_channels=16)


class BasicBlock(nn.Module):
    """Residual block: (3^3 conv, BN, ReLU, 3^3 conv, BN) + shortcut, ReLU; shortcut is a
    1x1 conv + BN when the channel count changes (MinkowskiEngine's BasicBlock)."""

    def __init__(self, in_channels: int, channels: int) -> None:
        super().__init__()
        self.conv1 = SparseConv3d(in_channels, channels, kernel_size=3)
        self.bn1 = SparseBatchNorm(channels)
        self.conv2 = SparseConv3d(channels, channels, kernel_size=3)
        self.bn2 = SparseBatchNorm(channels)
        self.relu = SparseReLU(inplace=True)
        self.downsample = None
        if in_channels != channels:
            self.downsample = nn.Sequential(SparseConv3d(in_channels, channels, kernel_size=1),
                                            SparseBatchNorm(channels))

    def forward(self, x: SparseTensor) -> SparseTensor:
        out = self.relu(self.conv1(x, norm=self.bn1))
        out = self.conv2(out, norm=self.bn2)
        shortcut = x if self.downsample is None else _conv_norm(self.downsample, x)
        out.feats.add_(shortcut.feats)  # out is this block's own tensor
        return self.relu(out)


def _conv_norm(layers: nn.Sequential | nn.ModuleList, x: SparseTensor,
               target: SparseTensor | None = None) -> SparseTensor:
    """A (conv, BN[, ReLU]) sequence, the norm folded into the conv in eval mode."""
    conv, norm, *relu = layers
    out = conv(x, target, norm=norm)
    return relu[0](out) if relu else out


def _blocks(in_channels: int, channels: int, count: int) -> nn.Sequential:
    return nn.Sequential(*[BasicBlock(in_channels if i == 0 else channels, channels) for i in range(count)])


class ResUNet(nn.Module):
    """forward(x: SparseTensor at tensor_stride 1, (N, in_channels)) -> SparseTensor on the
    same sites with (N, out_channels) feats."""

    def __init__(self, config: ResUNetConfig) -> None:
        super().__init__()
        self.config = config
        c, p, n = config, config.planes, config.layers
        self.stem = nn.Sequential(SparseConv3d(c.in_channels, c.init_channels, c.conv1_kernel),
                                  SparseBatchNorm(c.init_channels), SparseReLU(inplace=True))
        self.down = nn.ModuleList()
        self.encoder = nn.ModuleList()
        channels = c.init_channels
        skips = [c.init_channels]
        for stage in range(4):
            # MinkUNet keeps the channel count through each downsampling conv
            self.down.append(nn.Sequential(SparseConv3d(channels, channels, kernel_size=2, stride=2),
                                           SparseBatchNorm(channels), SparseReLU(inplace=True)))
            self.encoder.append(_blocks(channels, p[stage], n[stage]))
            channels = p[stage] if n[stage] else channels
            skips.append(channels)
        self.up = nn.ModuleList()
        self.decoder = nn.ModuleList()
        for stage in range(4, NUM_STAGES):
            self.up.append(nn.ModuleList([SparseConv3d(channels, p[stage], kernel_size=2, stride=2,
                                                       transposed=True),
                                          SparseBatchNorm(p[stage]), SparseReLU(inplace=True)]))
            skip = skips[NUM_STAGES - 1 - stage]  # the encoder output one stride finer
            self.decoder.append(_blocks(p[stage] + skip, p[stage], n[stage]))
            channels = p[stage] if n[stage] else p[stage] + skip
        self.final = SparseConv3d(channels, c.out_channels, kernel_size=1, bias=True)

    def forward(self, x: SparseTensor) -> SparseTensor:
        if x.tensor_stride != 1 or x.num_channels != self.config.in_channels:
            raise ValueError(f"expected tensor_stride 1 and {self.config.in_channels} channels, got "
                             f"tensor_stride {x.tensor_stride} and {x.num_channels} channels")
        return self.final(self._unet(_conv_norm(self.stem, x)))

    def forward_ones(self, coords: Tensor) -> SparseTensor:
        """``forward`` of features of ones on these (N, 4) sites (the networks' input: the
        geometry is in the coordinates), with the stem conv as one occupancy matmul."""
        return self.final(self.decoder_ones(coords))

    def decoder_ones(self, coords: Tensor) -> SparseTensor:
        """``forward_ones`` without the final 1x1 conv: (N, planes[-1]) decoder features. That
        conv is linear per site, so a caller that needs its output at a few sites only applies
        it there (``final_linear``)."""
        conv, bn, relu = self.stem
        x = SparseTensor(coords, coords.new_ones((len(coords), 1), dtype=conv.weight.dtype))
        return self._unet(relu(ones_input_conv(x, conv, bn)))

    def final_linear(self) -> tuple[Tensor, Tensor]:
        """The final 1x1 conv as (out_channels, planes[-1]) weight and bias, ``F.linear``'s."""
        return self.final.weight[0].t(), self.final.bias

    def _unet(self, out: SparseTensor) -> SparseTensor:
        """The encoder and decoder after the stem, before the final conv."""
        skips = [out]
        for down, blocks in zip(self.down, self.encoder, strict=True):
            out = blocks(_conv_norm(down, out))
            skips.append(out)
        skips.pop()  # the stride-16 output is the decoder's input, not a skip
        for up, blocks in zip(self.up, self.decoder, strict=True):
            skip = skips.pop()
            out = blocks(sparse_cat(_conv_norm(up, out, skip), skip))
        return out

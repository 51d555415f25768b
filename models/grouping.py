"""Cylinder grouping of seed features around each grasp: GSNet's CloudCrop and the paper's ERF.

One module family, switched by ``GroupingConfig`` (the paper's ablations are configs):
    gsnet        one cylinder r = 0.05, shared MLP (3 + C, 256, 256), max-pool   (GSNet CloudCrop)
    erf-no-pa    MrCG: four radii, each grouped and pooled, concatenated, fused (1024 -> 512)
    erf          MrCG + passive attention (PA)                                    (paper Sec. III-B)
    erf-no-mrcg  one cylinder + PA (the paper's "w/o MrCG" row)
    erf-cpu      erf at CPU size (groups 128-wide, 8 samples; fuse 256; PA hidden 256)

Cylinder query (pointnet2's CylinderQuery): a point p belongs to the cylinder of seed c with
grasp rotation R (columns: approach, closing, height) when, with q = R^T (p - c),
q_y^2 + q_z^2 < r^2 and hmin < q_x < hmax (strict). The first nsample members in point-index
order are kept; a short group is padded with its first member, an empty one with the seed
itself (only reachable when the query points do not include the seeds or hmin >= 0).
Grouped xyz are q / r (normalize_xyz): across the cylinder in (-1, 1) for every radius; along
the approach (hmin / r, hmax / r). MrCG changes only the radius (the paper's Eq. 3), every
cylinder keeps GSNet's height range.

Layouts: xyz (B, N, 3), features channels-first (B, C, N), rotations (B, M, 3, 3); inside the
group MLPs the tensors are channels-last (B, M, S, C) (``PointMLP``: faster on CPU).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import torch
from torch import nn

from graspd.models import native_conv
from graspd.models.folding import FoldCache

GSNET_RADIUS = 0.05  # CloudCrop cylinder radius, docs/CONVENTIONS.md "Network"
CYLINDER_HMIN = -0.02  # metres along the approach, GSNet
CYLINDER_HMAX = 0.04
NUM_SAMPLES = 16  # points per cylinder, GSNet
MRCG_RADII = (0.0125, 0.025, 0.0375, 0.05)  # paper Sec. III-B: uniform up to half the max width
SEED_DIM = 512  # backbone point features, docs/CONVENTIONS.md "Network"


@dataclass(frozen=True)
class GroupingConfig:
    """Everything the paper's ablations switch.

    radii: one cylinder per radius (metres); one radius and no fuse = GSNet's CloudCrop.
    group_widths: the per-radius shared MLP after (3 + seed_dim), BN + ReLU on every layer.
    share_mlp: one MLP for all radii instead of one per radius (default: per radius).
    fuse_widths: MLP over the concatenated pooled groups (len(radii) * group_widths[-1] in);
        empty = no fusion (required shape for the baseline's 256-d output).
    use_pa / pa_hidden / pa_residual: passive attention, see ``PassiveAttention``.
    """

    radii: tuple[float, ...] = (GSNET_RADIUS,)
    hmin: float = CYLINDER_HMIN
    hmax: float = CYLINDER_HMAX
    nsample: int = NUM_SAMPLES
    seed_dim: int = SEED_DIM
    group_widths: tuple[int, ...] = (256, 256)
    share_mlp: bool = False
    fuse_widths: tuple[int, ...] = ()
    use_pa: bool = False
    pa_hidden: int = 512
    pa_residual: bool = True

    def __post_init__(self) -> None:
        if not self.radii or any(not r > 0 for r in self.radii):
            raise ValueError(f"radii must be a non-empty tuple of positive radii, got {self.radii!r}")
        if list(self.radii) != sorted(set(self.radii)):
            raise ValueError(f"radii must be strictly increasing, got {self.radii!r}")
        if not self.hmin < self.hmax:
            raise ValueError(f"need hmin < hmax, got hmin={self.hmin}, hmax={self.hmax}")
        if self.nsample < 1:
            raise ValueError(f"nsample must be >= 1, got {self.nsample}")
        for name in ("seed_dim", "pa_hidden"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if not self.group_widths or any(w < 1 for w in self.group_widths):
            raise ValueError(f"group_widths must be non-empty positive widths, got {self.group_widths!r}")
        if any(w < 1 for w in self.fuse_widths):
            raise ValueError(f"fuse_widths must be positive, got {self.fuse_widths!r}")
        if len(self.radii) > 1 and not self.fuse_widths:
            raise ValueError(f"{len(self.radii)} radii need fuse_widths to merge their groups")

    @property
    def concat_dim(self) -> int:
        """Channels of the concatenated pooled groups."""
        return len(self.radii) * self.group_widths[-1]

    @property
    def out_dim(self) -> int:
        """Channels of the grouping output (the SWADNet input)."""
        return self.fuse_widths[-1] if self.fuse_widths else self.group_widths[-1]


GROUPING_CONFIGS: dict[str, GroupingConfig] = {
    "gsnet": GroupingConfig(),
    # MrCG's fusing MLP (1024, 512), docs/CONVENTIONS.md "Network"
    "erf-no-pa": GroupingConfig(radii=MRCG_RADII, fuse_widths=(512,)),
    "erf": GroupingConfig(radii=MRCG_RADII, fuse_widths=(512,), use_pa=True),
    "erf-no-mrcg": GroupingConfig(use_pa=True),
}


# -- query and group ---------------------------------------------------------------------------
class SeedFrames(NamedTuple):
    """Every point in every seed's grasp frame, q[b, m, n] = R[b, m]^T (p[b, n] - c[b, m]).

    x, y, z: (B, M, N) float, one plane per axis (x = along the approach); radial2 = y^2 + z^2
    and in_height = hmin < x < hmax, (B, M, N), are shared by every radius of MrCG.
    """

    x: torch.Tensor
    y: torch.Tensor
    z: torch.Tensor
    radial2: torch.Tensor
    in_height: torch.Tensor


def seed_frames(
    xyz: torch.Tensor, centers: torch.Tensor, rot: torch.Tensor, hmin: float = CYLINDER_HMIN,
    hmax: float = CYLINDER_HMAX,
) -> SeedFrames:
    """xyz: (B, N, 3); centers: (B, M, 3); rot: (B, M, 3, 3) -> ``SeedFrames``.

    Each axis is one batched matrix product, q_j = R_j . p - R_j . c: about 10x faster than
    rotating the (B, M, N, 3) differences with M tiny 3x3 products.
    """
    points_t = xyz.transpose(1, 2)  # (B, 3, N)
    center_proj = torch.matmul(centers[:, :, None, :], rot)[:, :, 0]  # (B, M, 3): R_j . c
    x, y, z = (torch.baddbmm(-center_proj[..., j:j + 1], rot[..., j], points_t) for j in range(3))
    return SeedFrames(x, y, z, torch.addcmul(y * y, z, z), (x > hmin) & (x < hmax))


def cylinder_members(
    frames: SeedFrames, radius: float, nsample: int, center_index: torch.Tensor | None = None
) -> torch.Tensor:
    """The first nsample points (index order) inside each cylinder; see the module docstring.

    frames: from ``seed_frames`` (it holds the height range); center_index: (B, M) int64 index
    of each seed among the N points (the fill of an empty cylinder), None = index 0 (pointnet2's).
    Returns: (B, M, nsample) int64 indices into N.
    """
    B, M, N = frames.x.shape
    inside = (frames.radial2 < radius**2) & frames.in_height
    # Members keep their index as key, non-members sort last: the k smallest keys are the
    # first k members in index order.
    keys = torch.where(inside, torch.arange(N, device=inside.device), N)
    k = min(nsample, N)
    first_k = keys.topk(k, dim=-1, largest=False, sorted=True).values  # (B, M, k)
    if center_index is None:
        center_index = torch.zeros(B, M, dtype=torch.int64, device=inside.device)
    head = torch.where(first_k[..., 0] < N, first_k[..., 0], center_index)  # first member, or the fill
    idx = torch.where(first_k < N, first_k, head[..., None])
    if k < nsample:
        idx = torch.cat([idx, head[..., None].expand(B, M, nsample - k)], dim=-1)
    return idx


def cylinder_query(
    xyz: torch.Tensor, centers: torch.Tensor, rot: torch.Tensor, radius: float, hmin: float = CYLINDER_HMIN,
    hmax: float = CYLINDER_HMAX, nsample: int = NUM_SAMPLES, center_index: torch.Tensor | None = None,
) -> torch.Tensor:
    """Indices of the points in each seed's cylinder: (B, M, nsample) int64 (module docstring).

    xyz: (B, N, 3); centers: (B, M, 3); rot: (B, M, 3, 3); center_index: (B, M) int64 or None.
    """
    return cylinder_members(seed_frames(xyz, centers, rot, hmin, hmax), radius, nsample, center_index)


def grouped_xyz(frames: SeedFrames, idx: torch.Tensor, radius: float) -> torch.Tensor:
    """Grasp-frame coordinates of the members over the radius: idx (B, M, S) -> (B, M, S, 3)."""
    return torch.stack([plane.gather(2, idx) for plane in (frames.x, frames.y, frames.z)], dim=-1) / radius


class Group(NamedTuple):
    """The cylinders of one radius: idx (B, M, S) int64 members; xyz (B, M, S, 3) float their
    grasp-frame coordinates over the radius."""

    idx: torch.Tensor
    xyz: torch.Tensor


def cylinder_groups(
    xyz: torch.Tensor, centers: torch.Tensor, rot: torch.Tensor, radii: tuple[float, ...], hmin: float,
    hmax: float, nsample: int, center_index: torch.Tensor,
) -> list[Group]:
    """Every radius's ``Group`` (radii ascending): ``cylinder_members`` and ``grouped_xyz``.

    On the CPU in float32 one compiled loop (models/native_conv.py) scans each seed's points
    once for all radii and stops when its cylinders are full: 0.25x the torch ops' time for
    erf-cpu's four radii (docs/results/journal "Ninth pass"). Its members are the torch ops' but
    where float rounding puts a point on the other side of a cylinder's surface.
    """
    if native_conv.queries_cylinders(xyz, centers, rot, radii):
        idx, grouped = native_conv.cylinder_query(xyz, centers, rot, radii, hmin, hmax, nsample, center_index)
        return [Group(i, g) for i, g in zip(idx, grouped, strict=True)]
    frames = seed_frames(xyz, centers, rot, hmin, hmax)
    groups = []
    for radius in radii:
        idx = cylinder_members(frames, radius, nsample, center_index)
        groups.append(Group(idx, grouped_xyz(frames, idx, radius)))
    return groups


def group_points(
    frames: SeedFrames, features: torch.Tensor | None, idx: torch.Tensor, radius: float
) -> torch.Tensor:
    """GSNet's grouped tensor: grasp-frame, radius-normalised xyz with their features.

    frames: from ``seed_frames``; features: (B, C, N) or None; idx: (B, M, S) int64.
    Returns: (B, 3 + C, M, S), channels [q / radius, features]. (The modules compute the same
    thing channels-last and project the features first; this is the explicit form.)
    """
    xyz = grouped_xyz(frames, idx, radius)
    if features is None:
        return xyz.permute(0, 3, 1, 2).contiguous()
    grouped = gather_rows(features.transpose(1, 2), idx)  # (B, M, S, C)
    return torch.cat([xyz, grouped], dim=-1).permute(0, 3, 1, 2).contiguous()


def gather_rows(table: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """out[b, m, s] = table[b, idx[b, m, s]]: table (B, N, C), idx (B, M, S) -> (B, M, S, C).

    index_select on a flat (B*N, C) table: far cheaper backward than advanced indexing.
    """
    B, N, C = table.shape
    flat = (idx + torch.arange(B, device=idx.device).view(B, 1, 1) * N).reshape(-1)
    return table.reshape(B * N, C).index_select(0, flat).view(*idx.shape, C)


def _check_inputs(xyz: torch.Tensor, features: torch.Tensor, rot: torch.Tensor, seed_dim: int) -> None:
    if xyz.ndim != 3 or xyz.shape[-1] != 3:
        raise ValueError(f"seed xyz must be (B, M, 3), got {tuple(xyz.shape)}")
    B, M, _ = xyz.shape
    if features.shape != (B, seed_dim, M):
        raise ValueError(f"seed features must be (B, C, M) = {(B, seed_dim, M)}, got {tuple(features.shape)}")
    if rot.shape != (B, M, 3, 3):
        raise ValueError(f"rotations must be (B, M, 3, 3) = {(B, M, 3, 3)}, got {tuple(rot.shape)}")


# -- modules -----------------------------------------------------------------------------------
class PointMLP(nn.Module):
    """GSNet's SharedMLP (1x1 Conv2d, no bias, BatchNorm, ReLU per layer), channels-last.

    A 1x1 Conv2d on (B, C, M, S) is a Linear on (B, M, S, C) rows (weight = conv.weight[..., 0, 0]);
    on CPU the channels-last matmul and the max-pool over S run about 2x faster than NCHW convs.
    In eval mode each norm is folded into its linear (models/folding.py).
    forward(x (..., in_dim)) -> (..., widths[-1]).
    """

    def __init__(self, in_dim: int, widths: tuple[int, ...]) -> None:
        super().__init__()
        dims = (in_dim, *widths)
        pairs = zip(dims[:-1], dims[1:], strict=True)
        self.linears = nn.ModuleList(nn.Linear(i, o, bias=False) for i, o in pairs)
        self.norms = nn.ModuleList(nn.BatchNorm1d(w) for w in widths)
        self._folds = [FoldCache() for _ in widths]

    def layer(self, k: int) -> tuple[torch.Tensor, torch.Tensor | None, nn.BatchNorm1d | None]:
        """Layer k as (weight (out, in), bias, the norm still to apply): its norm folded in
        where it folds (models/folding.py)."""
        return self._folds[k](self.linears[k].weight, None, self.norms[k], axis=0)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        weight, bias, norm = self.layer(0)
        return self.after_first_linear(nn.functional.linear(x, weight, bias), norm)

    def after_first_linear(self, h: torch.Tensor, norm: nn.BatchNorm1d | None) -> torch.Tensor:
        """The rest of the MLP, given the first layer's output h (..., widths[0]) from
        ``layer(0)`` and the norm that layer leaves to apply."""
        shape = h.shape[:-1]
        h = h.reshape(-1, h.shape[-1])
        for k in range(len(self.linears)):
            if k:
                weight, bias, norm = self.layer(k)
                h = nn.functional.linear(h, weight, bias)
            h = torch.relu_(h if norm is None else norm(h))
        return h.view(*shape, h.shape[-1])


class SharedMLP1d(nn.Sequential):
    """1x1 Conv1d (no bias) + BatchNorm1d + ReLU per layer, on (B, C, M)."""

    def __init__(self, in_dim: int, widths: tuple[int, ...]) -> None:
        layers: list[nn.Module] = []
        for width in widths:
            layers += [nn.Conv1d(in_dim, width, 1, bias=False), nn.BatchNorm1d(width), nn.ReLU(inplace=True)]
            in_dim = width
        super().__init__(*layers)


class CylinderGrouping(nn.Module):
    """GSNet's CloudCrop: one cylinder per seed, shared MLP, max-pool over the samples.

    The seeds are both the cylinder centres and the points grouped (GSNet groups the M seeds).
    forward(seed_xyz (B, M, 3), seed_features (B, C, M), rot (B, M, 3, 3)) -> (B, W, M),
    W = config.group_widths[-1]. ``radius`` overrides config.radii[0] (MrCG builds one per
    radius); ``mlp`` shares a PointMLP between groupings.
    Computes mlp(group_points(...)).amax over the samples, with the first layer applied before
    the gather: W [q; f[idx]] = W_q q + (W_f f)[idx], so the M seed features are projected once
    instead of M x nsample times (nsample x fewer multiply-adds in the widest layer).
    """

    def __init__(
        self, config: GroupingConfig, radius: float | None = None, mlp: PointMLP | None = None
    ) -> None:
        super().__init__()
        if radius is None and len(config.radii) != 1:
            raise ValueError(f"CylinderGrouping groups one radius; config has {config.radii!r}: pass radius=")
        self.config = config
        self.radius = config.radii[0] if radius is None else float(radius)
        self.mlp = PointMLP(3 + config.seed_dim, config.group_widths) if mlp is None else mlp

    def pooled(self, group: Group, features: torch.Tensor) -> torch.Tensor:
        """MLP over this radius's group (``cylinder_groups``), max-pool -> (B, W, M)."""
        weight, bias, norm = self.mlp.layer(0)  # (W0, 3 + C): xyz columns first, as group_points
        projected = nn.functional.linear(features.transpose(1, 2), weight[:, 3:], bias)  # (B, N, W0)
        gathered = gather_rows(projected, group.idx)  # (B, M, S, W0)
        # + the xyz columns' product, added by the matmul itself (no pass of its own)
        h = torch.addmm(gathered.view(-1, gathered.shape[-1]), group.xyz.reshape(-1, 3), weight[:, :3].T)
        pooled = self.mlp.after_first_linear(h.view(gathered.shape), norm).amax(dim=2)
        return pooled.transpose(1, 2).contiguous()

    def forward(self, seed_xyz: torch.Tensor, seed_features: torch.Tensor, rot: torch.Tensor) -> torch.Tensor:
        _check_inputs(seed_xyz, seed_features, rot, self.config.seed_dim)
        c = self.config
        group, = cylinder_groups(seed_xyz, seed_xyz, rot, (self.radius,), c.hmin, c.hmax, c.nsample,
                                 _seed_index(seed_xyz))
        return self.pooled(group, seed_features)


class MultiRadiiCylinderGrouping(nn.Module):
    """MrCG, paper Sec. III-B: one cylinder grouping per radius, pooled groups concatenated
    (Eq. 4) and fused by a 1x1-conv MLP (BN + ReLU), e.g. 4 x 256 = 1024 -> 512.

    Each radius has its own MLP unless config.share_mlp: grouped xyz are divided by their
    radius, so a shared MLP would see every scale in the same normalised coordinates and could
    not tell them apart before the fusion; separate MLPs (as PointNet++'s multi-scale grouping)
    let each scale learn its own filters, at len(radii) x the group parameters.
    forward(seed_xyz (B, M, 3), seed_features (B, C, M), rot (B, M, 3, 3)) -> (B, out_dim, M).
    """

    def __init__(self, config: GroupingConfig) -> None:
        super().__init__()
        if not config.fuse_widths:
            raise ValueError("MultiRadiiCylinderGrouping needs config.fuse_widths")
        self.config = config
        shared = PointMLP(3 + config.seed_dim, config.group_widths) if config.share_mlp else None
        self.groups = nn.ModuleList(CylinderGrouping(config, r, shared) for r in config.radii)
        self.fuse = SharedMLP1d(config.concat_dim, config.fuse_widths)

    def forward(self, seed_xyz: torch.Tensor, seed_features: torch.Tensor, rot: torch.Tensor) -> torch.Tensor:
        _check_inputs(seed_xyz, seed_features, rot, self.config.seed_dim)
        c = self.config
        groups = cylinder_groups(seed_xyz, seed_xyz, rot, c.radii, c.hmin, c.hmax, c.nsample,
                                 _seed_index(seed_xyz))
        return self.fuse(torch.cat([g.pooled(group, seed_features)
                                    for g, group in zip(self.groups, groups, strict=True)], dim=1))


class PassiveAttention(nn.Module):
    """PA, paper Sec. III-B (vague there; this is graspd's interpretation, docs/CONVENTIONS.md "Network").

    The paper: PA "guides the fused features", is "trained using features sampled from the
    grasp scene", and is needed because the larger receptive field brings noise. graspd reads
    it as a channel gate computed from the seed (graspable point) features alone:
        gate = sigmoid(Conv1d(C_seed -> hidden) + BN + ReLU -> Conv1d(hidden -> C_fused))
        out  = fused * (1 + gate)   (residual, default)   or   fused * gate   (residual=False)
    "Passive": the gate does not look at the grouped features it re-weights, only at the
    seed's own feature. The residual form starts near a plain (x 1.5) pass-through, so PA can
    only emphasise channels, never zero the MrCG signal out; residual=False is the pure gate.
    forward(fused (B, C_fused, M), seed_features (B, C_seed, M)) -> (B, C_fused, M).
    """

    def __init__(self, seed_dim: int, channels: int, hidden: int = 512, residual: bool = True) -> None:
        super().__init__()
        self.residual = residual
        self.gate = nn.Sequential(
            nn.Conv1d(seed_dim, hidden, 1, bias=False), nn.BatchNorm1d(hidden), nn.ReLU(inplace=True),
            nn.Conv1d(hidden, channels, 1),
        )

    def forward(self, fused: torch.Tensor, seed_features: torch.Tensor) -> torch.Tensor:
        gate = torch.sigmoid(self.gate(seed_features))
        return fused * (1.0 + gate) if self.residual else fused * gate


class GraspGrouping(nn.Module):
    """The grouping family: CloudCrop (one radius) or MrCG, then optional PA, from one config.

    forward(seed_xyz (B, M, 3) float, seed_features (B, seed_dim, M), rot (B, M, 3, 3) grasp
    rotations of the seeds' views) -> (B, config.out_dim, M). The same seed features are the
    grouped features and the PA input (GSNet feeds the ApproachNet-residual features here).
    """

    def __init__(self, config: GroupingConfig) -> None:
        super().__init__()
        self.config = config
        if config.fuse_widths:
            self.grouping: nn.Module = MultiRadiiCylinderGrouping(config)
        else:
            self.grouping = CylinderGrouping(config)
        self.attention = (
            PassiveAttention(config.seed_dim, config.out_dim, config.pa_hidden, config.pa_residual)
            if config.use_pa else None
        )

    def forward(self, seed_xyz: torch.Tensor, seed_features: torch.Tensor, rot: torch.Tensor) -> torch.Tensor:
        fused = self.grouping(seed_xyz, seed_features, rot)
        return fused if self.attention is None else self.attention(fused, seed_features)


def _seed_index(seed_xyz: torch.Tensor) -> torch.Tensor:
    B, M, _ = seed_xyz.shape
    return torch.arange(M, device=seed_xyz.device).expand(B, M)

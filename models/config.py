"""Named grasp-network configurations: the paper's ablations at paper size and CPU size.

    gsnet        GSNet baseline: one cylinder (r 0.05), no PA
    erf          the paper: MrCG (4 radii) + passive attention (Sec. III-B)
    erf-no-pa    MrCG alone (ablation "w/o PA")
    erf-no-mrcg  one cylinder + PA (ablation "w/o MrCG")
Each has a "-cpu" variant (a quarter-width backbone, narrower grouping, fewer seeds and
points) that a 2-core machine trains and serves; the shipped weights use those. GBS is an
inference switch of every configuration, not a configuration.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path

from graspd.core.discretisation import NUM_POINTS
from graspd.models.backbone import RESUNET_CPU, RESUNET_PAPER, ResUNetConfig
from graspd.models.grouping import GROUPING_CONFIGS, GroupingConfig
from graspd.models.sampling import GRASPNESS_THRESHOLD, NUM_SEEDS

VOXEL_SIZE = 0.005  # metres, GSNet
CPU_NUM_POINTS = 15000  # docs/CONVENTIONS.md "Network": 15,000-20,000 points
CPU_NUM_SEEDS = 512


@dataclass(frozen=True)
class ModelConfig:
    name: str
    backbone: ResUNetConfig = field(default_factory=lambda: RESUNET_PAPER)
    grouping: GroupingConfig = field(default_factory=GroupingConfig)
    num_seeds: int = NUM_SEEDS
    num_points: int = NUM_POINTS
    voxel_size: float = VOXEL_SIZE
    graspness_threshold: float = GRASPNESS_THRESHOLD

    def __post_init__(self) -> None:
        if self.grouping.seed_dim != self.backbone.out_channels:
            raise ValueError(f"{self.name}: grouping.seed_dim {self.grouping.seed_dim} must equal the "
                             f"backbone's out_channels {self.backbone.out_channels}")
        for name in ("num_seeds", "num_points"):
            if getattr(self, name) < 1:
                raise ValueError(f"{self.name}: {name} must be >= 1, got {getattr(self, name)}")
        if not self.voxel_size > 0:
            raise ValueError(f"{self.name}: voxel_size must be > 0, got {self.voxel_size}")

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, values: dict) -> ModelConfig:
        values = dict(values)
        backbone = ResUNetConfig.from_dict(values.pop("backbone"))
        grouping = {k: tuple(v) if isinstance(v, list) else v for k, v in values.pop("grouping").items()}
        return cls(backbone=backbone, grouping=GroupingConfig(**grouping), **values)


def _cpu(grouping: GroupingConfig) -> GroupingConfig:
    """The CPU-sized grouping of a paper grouping: 8 samples, 128-wide groups, 256 fused."""
    return dataclasses.replace(grouping, seed_dim=RESUNET_CPU.out_channels, nsample=8,
                               group_widths=(128, 128), fuse_widths=(256,) if grouping.fuse_widths else (),
                               pa_hidden=256)


def _registry() -> dict[str, ModelConfig]:
    configs = {}
    for name in ("gsnet", "erf", "erf-no-pa", "erf-no-mrcg"):
        grouping = GROUPING_CONFIGS[name]
        configs[name] = ModelConfig(name, grouping=grouping)
        configs[f"{name}-cpu"] = ModelConfig(f"{name}-cpu", backbone=RESUNET_CPU, grouping=_cpu(grouping),
                                             num_seeds=CPU_NUM_SEEDS, num_points=CPU_NUM_POINTS)
    return configs


MODEL_CONFIGS: dict[str, ModelConfig] = _registry()


def model_config(name: str) -> ModelConfig:
    """A registered config by name, or a ModelConfig saved as JSON (``to_dict``) at that path."""
    if name in MODEL_CONFIGS:
        return MODEL_CONFIGS[name]
    if name.endswith(".json") and Path(name).is_file():
        return ModelConfig.from_dict(json.loads(Path(name).read_text()))
    raise ValueError(f"unknown model config {name!r}: expected one of {sorted(MODEL_CONFIGS)} "
                     "or a config .json file")

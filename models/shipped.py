"""Where the checkpoints that ship inside the package live (models/checkpoints/, each with a
model card beside it: <name>.md)."""

from __future__ import annotations

from pathlib import Path

SHIPPED_DIR = Path(__file__).resolve().parent / "checkpoints"
SHIPPED_GRASP_CHECKPOINT = SHIPPED_DIR / "erf-cpu.pt"
SHIPPED_SEGMENTATION_CHECKPOINT = SHIPPED_DIR / "segmenter-cpu.pt"

"""Checkpoint files: weights, the model config and metadata, loaded without unpickling code.

A file is ``torch.save`` of a dict holding only tensors, strings and numbers, read back with
``torch.load(weights_only=True)``, so a checkpoint from an untrusted source cannot run code:
    {"format": "graspd-checkpoint", "version": 1, "kind": "grasp" | "segmentation",
     "config": <model config JSON>, "metadata": <JSON: data, steps, metrics, ...>,
     "state_dict": {name: tensor}}
Shipped weights are stored in float16 (half the size) and restored to float32.
"""

from __future__ import annotations

import hashlib
import json
import re
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch

from graspd.core.files import atomic_output

CHECKPOINT_FORMAT = "graspd-checkpoint"
CHECKPOINT_VERSION = 1
CARD_SHA256 = re.compile(r"SHA-256 `([0-9a-f]{12,64})`")  # as tools/ship_checkpoint.py writes it


class CheckpointError(ValueError):
    """A file that is not a readable graspd checkpoint (the message says why, in one line)."""


def save_checkpoint(path: str | Path, kind: str, config: dict[str, Any],
                    state_dict: dict[str, torch.Tensor], metadata: dict[str, Any] | None = None,
                    half: bool = False, extra: dict[str, Any] | None = None) -> None:
    """Write atomically. ``extra`` holds training state (optimizer, epoch, RNG) for resuming;
    it must also be tensors, strings, numbers, lists and dicts."""
    path = Path(path)
    def stored(v: torch.Tensor) -> torch.Tensor:
        v = v.detach().cpu()
        return v.to(torch.float16) if half and v.is_floating_point() else v

    payload = {"format": CHECKPOINT_FORMAT, "version": CHECKPOINT_VERSION, "kind": kind,
               "config": json.dumps(config, sort_keys=True),
               "metadata": json.dumps(metadata or {}, sort_keys=True),
               "state_dict": {k: stored(v) for k, v in state_dict.items()}, "extra": extra or {}}
    with atomic_output(path) as tmp:
        torch.save(payload, tmp)


def load_checkpoint(path: str | Path, kind: str | None = None,
                    map_location: str | torch.device = "cpu", check_card: bool = True) -> dict[str, Any]:
    """Read a checkpoint; returns {"kind", "config" (dict), "metadata" (dict), "state_dict"
    (float32 tensors), "extra"}. Raises FileNotFoundError or CheckpointError. check_card=False
    skips the model card's hash (for the tool that rewrites the card)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint not found: {path}")
    if check_card:
        check_model_card(path)
    try:
        payload = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as err:  # noqa: BLE001 - any failure to read is one clear error
        raise CheckpointError(f"{path} is not a readable checkpoint: {_first_line(err)}") from err
    if not isinstance(payload, dict) or payload.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(f"{path} is not a graspd checkpoint")
    if payload.get("version") != CHECKPOINT_VERSION:
        raise CheckpointError(f"{path} has checkpoint version {payload.get('version')}, "
                              f"this graspd reads {CHECKPOINT_VERSION}")
    if kind is not None and payload.get("kind") != kind:
        raise CheckpointError(f"{path} holds a {payload.get('kind')!r} model, expected {kind!r}")
    try:
        config, metadata = json.loads(payload["config"]), json.loads(payload["metadata"])
    except (KeyError, TypeError, json.JSONDecodeError) as err:
        raise CheckpointError(f"{path} has an unreadable config: {err}") from err
    weights = payload.get("state_dict")
    if not isinstance(weights, dict) or not all(isinstance(v, torch.Tensor) for v in weights.values()):
        raise CheckpointError(f"{path} has no state_dict of tensors")
    state = {k: (v.float() if v.is_floating_point() else v) for k, v in weights.items()}
    broken = [k for k, v in state.items() if v.is_floating_point() and not bool(torch.isfinite(v).all())]
    if broken:  # a damaged file would load, warm up and answer every request with nothing
        raise CheckpointError(f"{path}: {len(broken)} tensors hold NaN or inf values, first {broken[0]!r}")
    if not isinstance(config, dict):
        raise CheckpointError(f"{path} has a config that is not a JSON object")
    return {"kind": payload["kind"], "config": config, "metadata": metadata, "state_dict": state,
            "extra": payload.get("extra", {})}


def load_model(path: str | Path, kind: str, build: Callable[[dict[str, Any]], torch.nn.Module],
               map_location: str | torch.device = "cpu") -> tuple[torch.nn.Module, dict[str, Any]]:
    """``load_checkpoint``, then ``build(config)`` with the weights loaded -> (model, checkpoint).
    A config or weights that do not make the model are a CheckpointError as well."""
    state = load_checkpoint(path, kind=kind, map_location=map_location)
    try:
        model = build(state["config"])
        model.load_state_dict(state["state_dict"])
    except (KeyError, TypeError, ValueError, RuntimeError) as err:
        raise CheckpointError(f"{path}: its config and weights do not make a {kind} model: "
                              f"{_first_line(err)}") from err
    return model, state


def _first_line(err: BaseException) -> str:
    """"Type: first line of the message" for a one-line error (an empty file's has no text)."""
    return f"{type(err).__name__}: {(str(err).splitlines() or [''])[0][:200]}"


def file_sha256(path: str | Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def file_version(path: str | Path) -> str:
    """The first 12 hex digits of the file's SHA-256: the model version the server reports."""
    return file_sha256(path)[:12]


def check_model_card(path: str | Path) -> None:
    """A checkpoint with a model card beside it (NAME.md, tools/ship_checkpoint.py) must hash
    to the SHA-256 the card quotes: a corrupted or swapped file is refused before it is read."""
    path = Path(path)
    card = path.with_suffix(".md")
    if not card.is_file():
        return
    quoted = CARD_SHA256.search(card.read_text(errors="replace"))
    if quoted is None:
        return
    actual = file_sha256(path)
    if not actual.startswith(quoted.group(1)):
        raise CheckpointError(f"{path}: SHA-256 {actual[:16]}... does not match its model card {card.name} "
                              f"({quoted.group(1)[:16]}...): a corrupted or replaced file")

"""Copy a trained checkpoint into models/checkpoints/ (float16) and write its model card.

    python tools/ship_checkpoint.py runs/erf-cpu/erf-cpu.pt --out models/checkpoints/erf-cpu.pt \
        --metrics seen=reports/seen_erf-cpu.json --metrics similar=... --command "grasp-train ..."

With CHECKPOINT == --out only the card is rewritten (new reports for a shipped file, no
checkpoint churn). The card (<out>.md) holds the config, the data, the training (steps,
epochs, wall time, final losses, the command) and the metrics, all read from the
checkpoint's metadata and the given reports (grasp-eval reports for a grasp network,
grasp-segeval reports for a segmenter), so the card cannot drift from the file it describes.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

from graspd.core.files import write_text_atomic
from graspd.models.checkpoint_io import file_sha256, file_version, load_checkpoint, save_checkpoint
from graspd.training.loop import COSINE, LR_DECAY

GRASP_COLUMNS = ("AP", "AP0.8", "AP0.4")
SCALES = ("small", "medium", "large")
SEGMENTATION_COLUMNS = ("overlap_precision", "overlap_recall", "overlap_f", "mean_iou", "objects_075")


def metrics_table(kind: str, reports: dict[str, dict]) -> list[str]:
    if kind == "grasp":
        lines = ["| split | AP | AP0.8 | AP0.4 | AP_S | AP_M | AP_L | frames |",
                 "|---|---|---|---|---|---|---|---|"]
        for split, r in reports.items():
            scale = [r["scale"][s]["AP"] for s in SCALES]
            values = [r[c] for c in GRASP_COLUMNS] + scale
            lines.append(f"| {split} | " + " | ".join(f"{v:.2f}" for v in values) + f" | {r['frames']} |")
        return lines
    lines = ["| split | " + " | ".join(SEGMENTATION_COLUMNS) + " | frames |",
             "|---|" + "---|" * (len(SEGMENTATION_COLUMNS) + 1)]
    for split, r in reports.items():
        lines.append(f"| {split} | " + " | ".join(f"{r[c]:.3f}" for c in SEGMENTATION_COLUMNS)
                     + f" | {r['frames']} |")
    return lines


def schedule(train: dict, steps: int) -> str:
    """The lr schedule a checkpoint trained with, in words; a snapshot before a cosine's end
    names the lr it stopped at."""
    lr = train.get("lr", "?")
    if train.get("lr_schedule") != COSINE:
        return f"lr {lr} x {LR_DECAY} per epoch"
    end = train["max_steps"]
    if steps >= end:
        return f"lr {lr} annealed to 0 by a cosine over the run"
    reached = lr * (1 + math.cos(math.pi * steps / end)) / 2
    return f"lr {lr} by a cosine to 0 at step {end}; these are the weights of step {steps}, lr {reached:.2g}"


def data_line(meta: dict, card: Path) -> str:
    """The card's data sentence, from the training set's dataset.json; where that set is not on
    this machine (a card rewritten for new reports), the sentence the card already has."""
    data = Path(meta["data"])
    train = meta.get("train_config", {})
    if not (data / "dataset.json").is_file() and card.is_file():
        previous = card.read_text().split("## Data\n", 1)
        if len(previous) == 2 and previous[1].startswith(f"`{data}`"):
            return previous[1].split("\n", 1)[0]
    dataset = json.loads((data / "dataset.json").read_text()) if (data / "dataset.json").is_file() else {}
    return (f"`{data}`: {meta.get('frames', '?')} frames, split {dataset.get('split', '?')!r}, "
            + (f"its first {train['scenes']} of {dataset.get('num_scenes', '?')} scenes"
               if train.get("scenes") else f"{dataset.get('num_scenes', '?')} scenes")
            + f" x {dataset.get('views_per_scene', '?')} views, "
            f"{len(dataset.get('objects', {}))} objects (graspd synthetic scenes; regenerate with the "
            "commands in docs/RESULTS.md).")


def model_card(name: str, state: dict, path: Path, reports: dict[str, dict], command: str, notes: str) -> str:
    meta = state["metadata"]
    losses = ", ".join(f"{k} {v:.4f}" for k, v in meta.get("final_losses", {}).items())
    train = meta.get("train_config", {})
    lines = [
        f"# {name} ({state['kind']} model)", "",
        f"File `{path.name}`: {path.stat().st_size / 1e6:.1f} MB, float16 weights restored to float32 "
        "at load, "
        f"SHA-256 `{file_sha256(path)}` (checked at load; its first 12 digits, `{file_version(path)}`, "
        "are the version the server reports). Loads with "
        "`torch.load(weights_only=True)` (`graspd.models.checkpoint_io`).", "",
        "## Config", "```json", json.dumps(state["config"], indent=1, sort_keys=True), "```", "",
        "## Data", data_line(meta, path.with_suffix(".md")), "",
        "## Training",
        f"- {meta['steps']} steps of batch {train.get('batch_size', '?')} = "
        f"{meta['steps'] * train.get('batch_size', 0) / meta['frames']:.2f} passes over the "
        f"{meta['frames']} frames, {meta['wall_seconds'] / 3600:.2f} h of compute on a 2-core CPU "
        "(one thread, sharing the cores with the other trainings)",
        *([f"- started from `{meta['init']['path']}` (version `{meta['init']['version']}`, "
           f"{meta['init']['steps']} steps of its own), with a fresh optimizer and schedule"]
          if meta.get("init") else []),
        f"- Adam, {schedule(train, meta['steps'])}, seed {train.get('seed', '?')}",
        f"- final losses: {losses}",
        f"- command: `{command}`", "",
        "## Metrics", *metrics_table(state["kind"], reports), "",
    ]
    if notes:
        lines += ["## Notes", notes, ""]
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("checkpoint", type=Path)
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--metrics", action="append", default=[], metavar="SPLIT=REPORT.json")
    parser.add_argument("--command", required=True, help="the training command, for the card")
    parser.add_argument("--notes", default="")
    args = parser.parse_args()
    state = load_checkpoint(args.checkpoint, check_card=False)  # this writes the card anew
    if args.checkpoint.resolve() != args.out.resolve():  # in place: rewrite the card, keep the bytes
        save_checkpoint(args.out, state["kind"], state["config"], state["state_dict"], state["metadata"],
                        half=True)
    reports = {}
    for item in args.metrics:
        split, report = item.split("=", 1)
        reports[split] = json.loads(Path(report).read_text())
    card = model_card(args.out.stem, state, args.out, reports, args.command, args.notes)
    write_text_atomic(args.out.with_suffix(".md"), card)
    print(f"wrote {args.out} ({args.out.stat().st_size / 1e6:.1f} MB) and {args.out.with_suffix('.md')}")


if __name__ == "__main__":
    main()

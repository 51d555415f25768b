"""The clutter-removal metrics (paper Sec. IV-E, VGN), from round records as JSON dicts.

SR (success rate) = successes / executed attempts; completion rate = objects removed /
objects placed; both with Wilson 95 % intervals. An attempt with no feasible grasp executes
nothing: it counts towards the round's failures in a row but not in SR's denominator.
SR is also split by the grasped object's class (small vs medium-large) and by the executed
grasp's width class (Ma et al.: < 4 cm, 4-7 cm, >= 7 cm).
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Iterable, Sequence

import numpy as np

from graspd.core.grasp_set import WIDTH_CLASSES, width_class_masks
from graspd.sim_client.grasp_execution import NO_FEASIBLE_GRASP, OUTCOMES, SUCCESS

Z_95 = 1.959964  # two-sided 95 % normal quantile
OBJECT_CLASSES = ("small", "medium_large")


def wilson_interval(successes: int, trials: int, z: float = Z_95) -> tuple[float, float]:
    """Wilson score interval of a binomial rate; (0, 1) when there are no trials."""
    if trials == 0:
        return 0.0, 1.0
    p = successes / trials
    denominator = 1.0 + z * z / trials
    centre = (p + z * z / (2 * trials)) / denominator
    half = z * math.sqrt(p * (1 - p) / trials + z * z / (4 * trials * trials)) / denominator
    return max(0.0, centre - half), min(1.0, centre + half)


def rate(successes: int, trials: int) -> dict:
    lo, hi = wilson_interval(successes, trials)
    return {"successes": successes, "trials": trials, "rate": successes / trials if trials else None,
            "ci95": [lo, hi]}


def executed(attempts: Iterable[dict]) -> list[dict]:
    return [a for a in attempts if a["outcome"] != NO_FEASIBLE_GRASP]


def summarize(rounds: Sequence[dict]) -> dict:
    """Totals over rounds: SR, completion, outcome counts, SR by object and width class."""
    attempts = [a for r in rounds for a in r["attempts"]]
    done = executed(attempts)
    wins = [a["outcome"] == SUCCESS for a in done]
    placed = sum(len(r["placed"]) for r in rounds)
    removed = sum(len(r["removed"]) for r in rounds)
    by_object = {c: rate(sum(w for a, w in zip(done, wins, strict=True) if a["target_class"] == c),
                         sum(a["target_class"] == c for a in done)) for c in OBJECT_CLASSES}
    widths = np.array([a["grasp"]["width"] for a in done], dtype=np.float32)
    masks = width_class_masks(widths)
    by_width = {c: rate(int(np.sum(np.asarray(wins, dtype=bool) & masks[c])), int(masks[c].sum()))
                for c in WIDTH_CLASSES}
    return {"rounds": len(rounds), "attempts": len(done), "sr": rate(sum(wins), len(done)),
            "completion": rate(removed, placed), "placed": placed, "removed": removed,
            "outcomes": {o: sum(a["outcome"] == o for a in attempts) for o in OUTCOMES},
            "ended_by": dict(Counter(r["ended_by"] for r in rounds)),
            "sr_by_object": by_object, "sr_by_width": by_width}


def paired_by_scene(a: Sequence[dict], b: Sequence[dict]) -> dict:
    """a - b over the scenes (seeds) both ran: per-scene completion and SR differences, mean and
    standard error; SR of a scene with no executed attempt is left out of its mean."""
    first = {(r["scene"], r["seed"]): r for r in a}
    second = {(r["scene"], r["seed"]): r for r in b}
    shared = sorted(set(first) & set(second))

    def per_scene(r: dict) -> tuple[float, float | None]:
        done = executed(r["attempts"])
        sr = sum(x["outcome"] == SUCCESS for x in done) / len(done) if done else None
        return len(r["removed"]) / max(1, len(r["placed"])), sr

    completion, sr = [], []
    for key in shared:
        (ca, sa), (cb, sb) = per_scene(first[key]), per_scene(second[key])
        completion.append(ca - cb)
        if sa is not None and sb is not None:
            sr.append(sa - sb)
    return {"scenes": len(shared), "completion": _mean_se(completion), "sr": _mean_se(sr),
            "wins_ties_losses": [sum(d > 0 for d in completion), sum(d == 0 for d in completion),
                                 sum(d < 0 for d in completion)]}


def _mean_se(values: list[float]) -> dict:
    if not values:
        return {"n": 0, "mean": None, "se": None}
    v = np.asarray(values, dtype=np.float64)
    se = float(v.std(ddof=1) / math.sqrt(len(v))) if len(v) > 1 else None
    return {"n": len(v), "mean": float(v.mean()), "se": se}


def format_rate(r: dict) -> str:
    if r["rate"] is None:
        return "-"
    lo, hi = r["ci95"]
    return f"{r['rate']:.2f} [{lo:.2f}, {hi:.2f}] ({r['successes']}/{r['trials']})"


def markdown_table(rows: Sequence[tuple[str, dict]]) -> str:
    """One row per (label, summary): attempts, SR and completion with 95 % intervals, outcomes,
    SR by object and width class."""
    head = ["planner", "rounds", "attempts", "SR [95% CI]", "completion [95% CI]",
            *(o.replace("_", " ") for o in OUTCOMES[1:]), "SR small obj", "SR medium-large obj",
            *(f"SR {c} width" for c in WIDTH_CLASSES)]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for label, s in rows:
        cells = [label, str(s["rounds"]), str(s["attempts"]), format_rate(s["sr"]),
                 format_rate(s["completion"]),
                 *(str(s["outcomes"][o]) for o in OUTCOMES[1:]),
                 *(format_rate(s["sr_by_object"][c]) for c in OBJECT_CLASSES),
                 *(format_rate(s["sr_by_width"][c]) for c in WIDTH_CLASSES)]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"

"""SR, completion, Wilson intervals and paired scene differences from round records."""

from __future__ import annotations

import pytest

from graspd.sim_client.sim_metrics import markdown_table, paired_by_scene, summarize, wilson_interval


def attempt(outcome: str, width: float = 0.05, target_class: str = "small") -> dict:
    grasp = None if outcome == "no_feasible_grasp" else {"width": width}
    return {"outcome": outcome, "grasp": grasp, "target_class": target_class if grasp else None}


def round_record(seed: int, placed: int, removed: int, outcomes: list[tuple]) -> dict:
    return {"scene": "small", "seed": seed, "placed": [f"o{i}" for i in range(placed)],
            "removed": [f"o{i}" for i in range(removed)],
            "ended_by": "cleared" if placed == removed else "failures",
            "attempts": [attempt(*o) for o in outcomes]}


def test_wilson_interval_matches_the_textbook_values():
    assert wilson_interval(8, 10) == pytest.approx((0.4902, 0.9433), abs=1e-4)
    assert wilson_interval(0, 10) == pytest.approx((0.0, 0.2775), abs=1e-4)
    assert wilson_interval(10, 10) == pytest.approx((0.7225, 1.0), abs=1e-4)
    assert wilson_interval(0, 0) == (0.0, 1.0)


def test_summary_counts_executed_attempts_and_splits_by_object_and_width():
    rounds = [
        round_record(0, 3, 3, [("success", 0.03), ("slipped", 0.05, "medium_large"), ("success", 0.05),
                               ("success", 0.075, "medium_large")]),
        round_record(1, 2, 1, [("success", 0.06), ("collision", 0.02), ("no_feasible_grasp",)]),
    ]
    s = summarize(rounds)
    assert s["attempts"] == 6 and s["sr"]["successes"] == 4 and s["sr"]["rate"] == pytest.approx(4 / 6)
    assert s["completion"]["successes"] == 4 and s["completion"]["trials"] == 5
    assert s["outcomes"] == {"success": 4, "slipped": 1, "nothing_grasped": 0, "collision": 1,
                             "no_feasible_grasp": 1}
    by_object = {c: (r["successes"], r["trials"]) for c, r in s["sr_by_object"].items()}
    assert by_object == {"small": (3, 4), "medium_large": (1, 2)}
    by_width = {c: (r["successes"], r["trials"]) for c, r in s["sr_by_width"].items()}
    assert by_width == {"small": (1, 2), "medium": (2, 3), "large": (1, 1)}
    assert s["ended_by"] == {"cleared": 1, "failures": 1}


def test_paired_differences_are_per_scene():
    a = [round_record(0, 2, 2, [("success",), ("success",)]),
         round_record(1, 2, 1, [("success",), ("slipped",)])]
    b = [round_record(0, 2, 1, [("success",), ("slipped",), ("slipped",)]),
         round_record(1, 2, 1, [("success",), ("slipped",)]), round_record(2, 2, 0, [("slipped",)])]
    paired = paired_by_scene(a, b)
    assert paired["scenes"] == 2 and paired["wins_ties_losses"] == [1, 1, 0]
    assert paired["completion"]["mean"] == pytest.approx(0.25) and paired["completion"]["n"] == 2
    assert paired["sr"]["mean"] == pytest.approx((1 - 1 / 3 + 0) / 2)


def test_markdown_table_has_one_row_per_planner():
    s = summarize([round_record(0, 1, 1, [("success",)])])
    table = markdown_table([("erf-cpu", s), ("gsnet-cpu", s)])
    lines = table.splitlines()
    assert len(lines) == 4 and lines[2].startswith("| erf-cpu | 1 | 1 | 1.00 [0.21, 1.00] (1/1) |")

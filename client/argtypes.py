"""argparse value types shared by graspd's command lines (grasp-client, grasp-eval)."""

from __future__ import annotations

import argparse
from collections.abc import Callable
from typing import TypeVar

Number = TypeVar("Number", int, float)


def at_least(kind: Callable[[str], Number], least: Number) -> Callable[[str], Number]:
    """An argparse ``type=`` that parses with ``kind`` and refuses values below ``least`` (and NaN)."""
    def parse(text: str) -> Number:
        value = kind(text)
        if not value >= least:
            raise argparse.ArgumentTypeError(f"must be >= {least}, got {text}")
        return value
    parse.__name__ = kind.__name__  # argparse names it in "invalid int value: '1.5'"
    return parse

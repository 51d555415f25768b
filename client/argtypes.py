"""Helpers shared by graspd's command lines: bounded value types, --version, and one line for
a file-system failure."""

from __future__ import annotations

import argparse
import functools
import importlib.metadata
import sys
from collections.abc import Callable, Sequence
from typing import NoReturn, TypeVar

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


def unit_interval(text: str) -> float:
    """An argparse ``type=``: a float in (0, 1] (a factor that may shrink, never zero; not NaN)."""
    value = float(text)
    if not 0 < value <= 1:
        raise argparse.ArgumentTypeError(f"must be in (0, 1], got {text}")
    return value


class OneLineErrorParser(argparse.ArgumentParser):
    """An ArgumentParser whose usage errors are one line on stderr (exit code 2), without the
    usage text: a container log or a script's stderr then holds just the reason."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message}\n")


def package_version() -> str:
    """graspd's version from the installed package's metadata (pyproject.toml)."""
    try:
        return importlib.metadata.version("graspd")
    except importlib.metadata.PackageNotFoundError:  # run from a source tree, not installed
        return "unknown (not installed)"


def add_version_flag(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    parser.add_argument("--version", action="version", version=f"%(prog)s {package_version()}")
    return parser


def reports_os_errors(prog: str) -> Callable[[Callable[..., int]], Callable[..., int]]:
    """Wrap a command's main(argv) so that a file-system failure mid-run (a full disk, a folder
    gone read-only) ends it with one line and exit code 1, not a traceback; every file graspd
    writes goes through core.files.atomic_output, so nothing half-written stays behind."""
    def wrap(main: Callable[..., int]) -> Callable[..., int]:
        @functools.wraps(main)
        def run(argv: Sequence[str] | None = None) -> int:
            try:
                return main(argv)
            except OSError as err:
                where = f": {err.filename}" if err.filename else ""
                print(f"{prog}: {err.strerror or err}{where}", file=sys.stderr)
                return 1
        return run
    return wrap

import argparse

import pytest

from graspd.client.argtypes import at_least, unit_interval


def test_at_least_parses_with_its_kind_and_keeps_the_bound():
    assert at_least(int, 1)("1") == 1
    assert at_least(float, 0.0)("0.25") == 0.25


@pytest.mark.parametrize("text", ["-1", "nan"])
def test_at_least_refuses_values_below_the_bound_and_nan(text):
    with pytest.raises(argparse.ArgumentTypeError, match=f"must be >= 0.0, got {text}"):
        at_least(float, 0.0)(text)


def test_argparse_names_the_kind_when_it_cannot_parse(capsys):
    parser = argparse.ArgumentParser()
    parser.add_argument("--top-k", type=at_least(int, 0))
    with pytest.raises(SystemExit):
        parser.parse_args(["--top-k", "1.5"])
    assert "--top-k: invalid int value: '1.5'" in capsys.readouterr().err


def test_unit_interval_takes_0_to_1_and_refuses_zero_above_one_and_nan():
    assert unit_interval("1") == 1.0 and unit_interval("0.01") == 0.01
    for text in ("0", "1.5", "-0.5", "nan"):
        with pytest.raises(argparse.ArgumentTypeError, match=rf"must be in \(0, 1\], got {text}"):
            unit_interval(text)

"""process.cliargs: the argument types every command line shares refuse bad text with a clear message."""

from __future__ import annotations

import argparse

import pytest

from process import cliargs

pytestmark = pytest.mark.unit


@pytest.mark.parametrize(
    "parse,text,want",
    [
        (cliargs.positive, "2.5", 2.5),
        (cliargs.nonneg, "0", 0.0),
        (cliargs.floats(3, "--pose"), "1,-2,0.5", (1.0, -2.0, 0.5)),
        (cliargs.int_range(1), "7", 7),
        (cliargs.int_range(1, 65535), "65535", 65535),
    ],
)
def test_good_values_parse(parse, text, want):
    assert parse(text) == want


@pytest.mark.parametrize(
    "parse,text,message",
    [
        (cliargs.positive, "0", "expected a finite number > 0, got '0'"),
        (cliargs.positive, "-5", "expected a finite number > 0"),
        (cliargs.positive, "abc", "expected a number, got 'abc'"),
        (cliargs.positive, "inf", "expected a finite number, got 'inf'"),
        (cliargs.nonneg, "-0.1", "expected a finite number >= 0"),
        (cliargs.nonneg, "nan", "expected a finite number, got 'nan'"),
        (cliargs.floats(3, "--pose"), "1,2", "--pose must be 3 comma-separated finite numbers, got '1,2'"),
        (cliargs.floats(2, "--point"), "1,nan", "--point must be 2 comma-separated finite numbers"),
        (cliargs.floats(2, "--point"), "1,x", "--point must be 2"),
        (cliargs.int_range(1), "0", "expected a positive integer, got '0'"),
        (cliargs.int_range(1), "1.5", "expected a positive integer"),
        (cliargs.int_range(1, 1000), "1001", "expected an integer in 1..1000, got '1001'"),
        (cliargs.int_range(0), "-1", "expected an integer >= 0"),
    ],
)
def test_bad_values_name_what_was_expected(parse, text, message):
    with pytest.raises(argparse.ArgumentTypeError) as exc:
        parse(text)
    assert message in str(exc.value)

"""Timers.section: the block's time is added once per use, nested sections each count,
and a block that raises is still timed (and the exception propagates)."""

from __future__ import annotations

import time

import pytest

from dbql_cli.timers import Timers


def test_sections_count_nested_and_raising_blocks():
    timers = Timers()
    with timers.section("outer"):
        for _ in range(3):
            with timers.section("inner"):
                time.sleep(0.001)
    with pytest.raises(ZeroDivisionError), timers.section("failing"):
        _ = 1 / 0
    timers.add("acting", 0.5, 10)  # ten calls summed by the caller
    assert timers.counts == {"outer": 1, "inner": 3, "failing": 1, "acting": 10}
    assert timers.totals["outer"] >= timers.totals["inner"] >= 0.003
    assert timers.as_dict()["means"]["acting"] == pytest.approx(0.05)

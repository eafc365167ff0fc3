"""deepsea_rl.evaluation.targets: the nine acceptance rows, counted on hand-made metrics."""

from __future__ import annotations

import copy

import pytest

from deepsea_rl.evaluation.targets import TARGETS, target_rows, targets_met


def _at_the_targets() -> dict:
    """metrics.json with every target row exactly at its threshold."""
    return {
        "obstacles": {"completion_rate": 0.96, "collision_rate": 0.02},
        "multidir": {"completion_rate": {"average": 0.96}},
        "straight": {"deviation": 0.20, "average_speed": 0.78},
        "s_path": {"completion_rate": 0.98, "deviation": 0.40, "average_speed": 0.75},
        "s_tight": {"completion_rate": 0.90},
    }


def test_a_value_equal_to_its_target_meets_it() -> None:
    """Every row exactly at its threshold: all nine met."""
    assert len(TARGETS) == 9 and targets_met(_at_the_targets()) == 9


@pytest.mark.parametrize(
    ("protocol", "key", "value"),
    [
        ("obstacles", ("completion_rate",), 0.958),
        ("obstacles", ("collision_rate",), 0.022),
        ("multidir", ("completion_rate", "average"), 0.9599),
        ("straight", ("deviation",), 0.201),
        ("straight", ("average_speed",), 0.779),
        ("s_path", ("deviation",), 0.41),
        ("s_tight", ("completion_rate",), 0.0),
    ],
)
def test_each_row_just_past_its_target_costs_one(protocol, key, value) -> None:
    """One row on the wrong side of its threshold (either direction): 8 of 9."""
    m = copy.deepcopy(_at_the_targets())
    node = m[protocol]
    for k in key[:-1]:
        node = node[k]
    node[key[-1]] = value
    assert targets_met(m) == 8
    (missed,) = [r for r in target_rows(m) if not r["met"]]
    assert missed["value"] == value


def test_a_missing_value_is_not_met_and_a_missing_key_is_named() -> None:
    """None (no successful trial) never meets; an absent protocol raises naming its key."""
    m = _at_the_targets()
    m["s_path"]["deviation"] = None
    rows = target_rows(m)
    assert targets_met(m) == 8 and rows[6]["value"] is None and not rows[6]["met"]
    del m["multidir"]
    with pytest.raises(KeyError, match="multidir.completion_rate.average"):
        targets_met(m)


def test_report_md_lists_the_targets_when_every_target_protocol_ran() -> None:
    """report.md gets an "Acceptance targets" table with the count; without multidir, none."""
    from deepsea_rl.evaluation.report import render_report

    m = _at_the_targets()
    m["straight"]["average_speed"] = 0.7
    m["multidir"].update(collision_rate={"average": 0.01}, timeout_rate={"average": 0.03})
    text = render_report({"meta": {"policy": {"name": "x"}}, **m})
    assert "## Acceptance targets" in text and "**8 of 9 met**" in text
    assert "| straight speed (m/s) | 0.700 | >= 0.78 | **no** |" in text
    del m["multidir"]
    assert "## Acceptance targets" not in render_report({"meta": {"policy": {"name": "x"}}, **m})

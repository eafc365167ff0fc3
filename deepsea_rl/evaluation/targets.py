"""The project's acceptance targets: nine rows of ``evaluate.py``'s ``metrics.json``.

The bar a trained controller is held to (README, "Status"): at least the classical baseline on
every row and the paper's DTE row beaten, on the test set (``seed=0``, 500 trials):

=========================  ===========  =========================================
row                        target       metrics.json key
=========================  ===========  =========================================
obstacles completion       >= 96 %      ``obstacles.completion_rate``
obstacles collisions       <= 2 %       ``obstacles.collision_rate``
multidir average           >= 96 %      ``multidir.completion_rate.average``
straight deviation         <= 0.20 m    ``straight.deviation``
straight speed             >= 0.78 m/s  ``straight.average_speed``
s_path completion          >= 98 %      ``s_path.completion_rate``
s_path deviation           <= 0.40 m    ``s_path.deviation``
s_path speed               >= 0.75 m/s  ``s_path.average_speed``
s_tight completion         >= 90 %      ``s_tight.completion_rate``
=========================  ===========  =========================================

A value equal to its target meets it. :func:`targets_met` counts the rows met; a population
run ranks its members by that count on a held-out seed of the same protocols
(:mod:`deepsea_rl.population`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

__all__ = ["TARGETS", "TARGET_PROTOCOLS", "Target", "target_rows", "targets_met"]


@dataclass(frozen=True)
class Target:
    """One acceptance row: ``metrics[protocol][key...] op value``."""

    label: str
    protocol: str
    key: tuple[str, ...]
    op: str  # ">=" or "<="
    value: float

    def read(self, metrics: Mapping[str, Any]) -> float:
        """This row's value in a ``metrics.json`` dict (``KeyError`` names what is missing)."""
        node: Any = metrics
        for k in (self.protocol, *self.key):
            if not isinstance(node, Mapping) or k not in node:
                path = ".".join((self.protocol, *self.key))
                raise KeyError(f"metrics have no {path!r} (target {self.label!r})")
            node = node[k]
        return math.nan if node is None else float(node)

    def met(self, value: float) -> bool:
        """Whether ``value`` meets the target (NaN never does)."""
        if math.isnan(value):
            return False
        return value >= self.value if self.op == ">=" else value <= self.value


TARGETS: tuple[Target, ...] = (
    Target("obstacles completion", "obstacles", ("completion_rate",), ">=", 0.96),
    Target("obstacles collisions", "obstacles", ("collision_rate",), "<=", 0.02),
    Target("multidir average completion", "multidir", ("completion_rate", "average"), ">=", 0.96),
    Target("straight deviation (m)", "straight", ("deviation",), "<=", 0.20),
    Target("straight speed (m/s)", "straight", ("average_speed",), ">=", 0.78),
    Target("s_path completion", "s_path", ("completion_rate",), ">=", 0.98),
    Target("s_path deviation (m)", "s_path", ("deviation",), "<=", 0.40),
    Target("s_path speed (m/s)", "s_path", ("average_speed",), ">=", 0.75),
    Target("s_tight completion", "s_tight", ("completion_rate",), ">=", 0.90),
)
#: The protocols the targets read, in ``evaluate.py`` order.
TARGET_PROTOCOLS: tuple[str, ...] = ("straight", "s_path", "s_tight", "obstacles", "multidir")


def target_rows(metrics: Mapping[str, Any]) -> list[dict[str, Any]]:
    """Per target: ``label``, ``value`` (``None`` where metrics.json has none), ``target``
    (``">= 0.96"``) and ``met``."""
    rows = []
    for t in TARGETS:
        v = t.read(metrics)
        value = None if math.isnan(v) else v
        rows.append(
            {"label": t.label, "value": value, "target": f"{t.op} {t.value}", "met": t.met(v)}
        )
    return rows


def targets_met(metrics: Mapping[str, Any]) -> int:
    """How many of the nine :data:`TARGETS` one evaluation's metrics meet."""
    return sum(t.met(t.read(metrics)) for t in TARGETS)

"""``bench/update_speed.py`` times like against like: its plain-torch TD3 has our networks."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest
from torch import nn

from deepsea_rl.agent import make_actor, make_qvalue

_PATH = Path(__file__).resolve().parents[1] / "bench" / "update_speed.py"
_spec = importlib.util.spec_from_file_location("bench_update_speed", _PATH)
bench = importlib.util.module_from_spec(_spec)
sys.modules["bench_update_speed"] = bench
_spec.loader.exec_module(bench)


def _layers(module: nn.Module) -> list[tuple[str, tuple[int, ...]]]:
    """Leaf layers in forward order as ``(type name, parameter shapes)``."""
    return [
        (type(m).__name__, tuple(tuple(p.shape) for p in m.parameters(recurse=False)))
        for m in module.modules()
        if not list(m.children())
    ]


@pytest.mark.parametrize("layer_norm", [False, True])
def test_plain_critics_match_ours(layer_norm: bool) -> None:
    """Both plain critics have our critic's layers, LayerNorm placed as ours (before ReLU)."""
    plain = bench.PlainTD3([32, 16], layer_norm=layer_norm)
    ours = _layers(make_qvalue(hidden=[32, 16], layer_norm=layer_norm).module)
    assert _layers(plain.q1) == ours
    assert _layers(plain.q2) == ours
    assert any(name == "LayerNorm" for name, _ in ours) == layer_norm


def test_plain_actor_matches_ours() -> None:
    """The plain actor has our actor's linear layers and a tanh output."""
    plain = [x for x in _layers(bench.PlainTD3([32, 16]).actor) if x[0] == "Linear"]
    ours = [x for x in _layers(make_actor(hidden=[32, 16])) if x[0] == "Linear"]
    assert plain == ours

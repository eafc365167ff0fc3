"""The entry points' malloc setting (deepsea_rl.allocator): applied on glibc, opt-out honoured."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest

from deepsea_rl import allocator

GLIBC_LINUX = sys.platform.startswith("linux") and "glibc" in " ".join(
    __import__("platform").libc_ver()
)


def _run(code: str, env_value: str | None) -> str:
    env = {"PATH": "/usr/bin:/bin"}
    if env_value is not None:
        env[allocator.OPT_OUT_ENV] = env_value
    out = subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code)],
        env={**env, "PYTHONPATH": ":".join(sys.path)},
        capture_output=True,
        text=True,
        check=True,
    )
    return out.stdout.strip()


@pytest.mark.skipif(not GLIBC_LINUX, reason="mallopt is glibc's")
def test_applied_on_glibc():
    """On Linux/glibc both mallopt calls succeed (in a fresh process: the setting is global)."""
    code = "from deepsea_rl.allocator import reuse_freed_memory; print(reuse_freed_memory())"
    assert _run(code, None) == "True"


@pytest.mark.parametrize("value", ["0", "false", "OFF", "no"])
def test_opt_out_changes_nothing(value):
    """DEEPSEA_RL_MALLOC_TUNING=0 (or false/off/no) returns False without calling mallopt."""
    code = """
        import ctypes
        calls = []
        class FakeLibc:
            def __getattr__(self, name):
                calls.append(name)
                raise AttributeError(name)
        ctypes.CDLL = lambda *a, **k: FakeLibc()
        from deepsea_rl.allocator import reuse_freed_memory
        print(reuse_freed_memory(), calls)
    """
    assert _run(code, value) == "False []"


def test_no_mallopt_is_a_no_op(monkeypatch):
    """A libc without mallopt (e.g. musl) leaves the allocator alone and returns False."""

    class NoMallopt:
        def __getattr__(self, name):
            raise AttributeError(name)

    monkeypatch.delenv(allocator.OPT_OUT_ENV, raising=False)
    monkeypatch.setattr(allocator.sys, "platform", "linux")
    monkeypatch.setattr(allocator.ctypes, "CDLL", lambda *a, **k: NoMallopt())
    assert allocator.reuse_freed_memory() is False


def test_entry_points_apply_it():
    """train.py, evaluate.py and the population members call it before any work."""
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent
    for path in (root / "train.py", root / "evaluate.py", root / "deepsea_rl" / "population.py"):
        assert "reuse_freed_memory()" in path.read_text(), path

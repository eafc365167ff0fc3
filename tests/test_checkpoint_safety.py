"""Safe checkpoint loading (weights_only), atomic writes and the last.prev.pt fallback (fast)."""

from __future__ import annotations

import ast
import io
import zipfile
from pathlib import Path

import pytest
import torch

from deepsea_rl.agent import make_actor
from deepsea_rl.checkpoint import (
    TRAINING_KEYS,
    CheckpointError,
    CorruptCheckpointError,
    actor_payload,
    load_actor,
    load_checkpoint,
    load_training_checkpoint,
    previous_checkpoint_path,
    read_run_facts,
    resolve_checkpoint_path,
    run_facts,
    safe_load,
    save_checkpoint,
)
from deepsea_rl.export import export_actor
from deepsea_rl.export import main as export_main
from deepsea_rl.policies import load_policy

ROOT = Path(__file__).resolve().parent.parent


class _WritesMarker:
    """Unpickling this runs ``exec``: it writes the marker file (the attack the loaders stop)."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (exec, (f"open({str(self.marker)!r}, 'w').write('pwned')",))


def _payload(hidden=(8, 8), **extra) -> dict:
    torch.manual_seed(1)
    return {**actor_payload(make_actor(hidden=hidden), list(hidden), {"seed": 1}), **extra}


def _training_payload(frames: int) -> dict:
    data = _payload(frames=frames)
    data["training"] = {k: {} for k in TRAINING_KEYS}
    data["training"]["counters"] = {"frames": frames}
    return data


@pytest.fixture
def evil(tmp_path):
    """(path of a checkpoint whose pickle would run code, marker file it would write)."""
    marker = tmp_path / "marker.txt"
    data = _payload()
    data["config"] = {"seed": 1, "hook": _WritesMarker(marker)}
    path = tmp_path / "evil.pt"
    torch.save(data, path)
    return path, marker


# ------------------------------------------------------------------------ weights_only loading
def test_code_running_pickle_is_refused_by_every_loader(evil, tmp_path):
    """load_checkpoint / load_actor / load_policy / resume / export refuse it; nothing runs."""
    path, marker = evil
    message = r"evil\.pt.*pickled Python objects \(builtins\.exec\).*allow_unsafe=true"
    for load in (safe_load, load_checkpoint, load_actor, load_policy, load_training_checkpoint):
        with pytest.raises(CheckpointError, match=message) as info:
            load(str(path))
        assert "\n" not in str(info.value)
        assert not marker.exists(), f"{load.__name__} ran the pickle's code"
    (tmp_path / "run" / "checkpoints").mkdir(parents=True)
    path.rename(tmp_path / "run" / "checkpoints" / "last.pt")
    with pytest.raises(CheckpointError, match=r"last\.pt.*\(builtins\.exec\)"):  # a run dir
        load_training_checkpoint(tmp_path / "run")
    with pytest.raises(SystemExit, match=r"error: checkpoint .*builtins\.exec"):
        export_main([str(tmp_path / "run"), str(tmp_path / "out.pt2")])
    assert not marker.exists() and not (tmp_path / "out.pt2").exists()


def test_legacy_serialization_pickle_is_refused_too(tmp_path):
    """The pre-zip torch.save format goes through the same weights_only unpickler."""
    marker = tmp_path / "marker.txt"
    path = tmp_path / "legacy.pt"
    torch.save({"format": _WritesMarker(marker)}, path, _use_new_zipfile_serialization=False)
    with pytest.raises(CheckpointError, match=r"legacy\.pt.*\((builtins\.)?exec\)"):
        load_checkpoint(path)
    assert not marker.exists()


def test_allow_unsafe_is_the_explicit_opt_in(evil):
    """With allow_unsafe the full pickle loader runs (the test payload is live), with a warning."""
    path, marker = evil
    with pytest.warns(UserWarning, match="allow_unsafe"):
        data = load_checkpoint(path, allow_unsafe=True)
    assert marker.read_text() == "pwned"
    assert data["config"]["hook"] is None  # exec's return value


def test_pt2_with_a_code_running_member_is_refused(tmp_path):
    """A .pt2 whose pickled member needs more than weights_only is refused before torch.export."""
    good = export_actor(make_actor(hidden=(8, 8)), tmp_path / "actor.pt2")
    marker = tmp_path / "marker.txt"
    evil = tmp_path / "evil.pt2"
    buf = io.BytesIO()
    torch.save({"x": _WritesMarker(marker)}, buf)
    with zipfile.ZipFile(good) as src, zipfile.ZipFile(evil, "w") as dst:
        names = src.namelist()
        target = next(n for n in names if "sample_inputs" in n)
        for name in names:
            dst.writestr(name, buf.getvalue() if name == target else src.read(name))
    with pytest.raises(CheckpointError, match=r"evil\.pt2.*sample_inputs.*builtins\.exec"):
        load_policy(str(evil))
    assert not marker.exists()
    assert load_policy(str(good)).policy_info["kind"] == "exported"


def test_corrupt_files_name_the_file(tmp_path):
    """Empty, truncated, garbage and TorchScript files: one-line CheckpointError naming them."""
    good = save_checkpoint(_payload(), tmp_path / "good.pt")
    blob = good.read_bytes()
    cases = {
        "empty.pt": (b"", r"empty\.pt.*empty \(0 bytes\)"),
        "cut.pt": (blob[: len(blob) // 2], r"cut\.pt.*could not be read"),
        "junk.pt": (b"not a checkpoint at all", r"junk\.pt.*could not be read"),
    }
    for name, (content, message) in cases.items():
        (tmp_path / name).write_bytes(content)
        with pytest.raises(CorruptCheckpointError, match=message) as info:
            load_checkpoint(tmp_path / name)
        assert "\n" not in str(info.value)
    script = torch.jit.script(torch.nn.Linear(12, 4))
    torch.jit.save(script, tmp_path / "model.ts")
    with pytest.warns(UserWarning), pytest.raises(CheckpointError, match="TorchScript archive"):
        load_checkpoint(tmp_path / "model.ts")


def test_save_refuses_entries_that_need_pickle(tmp_path):
    """Only tensors, plain containers, numbers and strings are written; the entry is named."""
    from omegaconf import OmegaConf

    with pytest.raises(ValueError, match=r"entry 'config' is a omegaconf\.dictconfig\.DictConfig"):
        save_checkpoint({**_payload(), "config": OmegaConf.create({"a": 1})}, tmp_path / "a.pt")
    with pytest.raises(ValueError, match=r"entry 'training\.where' is a pathlib\."):
        save_checkpoint({**_payload(), "training": {"where": tmp_path}}, tmp_path / "b.pt")
    assert not list(tmp_path.iterdir())


def test_only_the_documented_opt_in_loads_unsafely():
    """Every torch.load in the code passes weights_only=True, except safe_load's allow_unsafe."""
    unsafe, missing = [], []
    files = [*sorted((ROOT / "deepsea_rl").rglob("*.py")), *sorted(ROOT.glob("*.py"))]
    for file in files:
        for node in ast.walk(ast.parse(file.read_text())):
            if not (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)):
                continue
            if node.func.attr != "load" or getattr(node.func.value, "id", None) != "torch":
                continue
            kw = {k.arg: k.value for k in node.keywords}
            where = f"{file.relative_to(ROOT)}:{node.lineno}"
            value = kw.get("weights_only")
            if not isinstance(value, ast.Constant):
                missing.append(where)
            elif value.value is not True:
                unsafe.append(where)
    assert not missing, f"torch.load without an explicit weights_only=True: {missing}"
    assert len(unsafe) == 1 and unsafe[0].startswith("deepsea_rl/checkpoint.py"), unsafe


# ------------------------------------------------------------------------ crash-safe writes
def test_save_is_atomic_and_keeps_the_previous_file(tmp_path, monkeypatch):
    """A failing write leaves the old file; keep_previous keeps the replaced one as .prev.pt."""
    path = tmp_path / "checkpoints" / "last.pt"
    save_checkpoint(_training_payload(100), path, keep_previous=True)
    assert not previous_checkpoint_path(path).exists()
    save_checkpoint(_training_payload(200), path, keep_previous=True)
    assert load_checkpoint(previous_checkpoint_path(path))["frames"] == 100
    assert load_checkpoint(path)["frames"] == 200

    def dies_mid_write(obj, f, *a, **k):
        f.write(b"PK\x03\x04 half a zip")
        raise OSError("disk full")

    monkeypatch.setattr(torch, "save", dies_mid_write)
    with pytest.raises(OSError, match="disk full"):
        save_checkpoint(_training_payload(300), path, keep_previous=True)
    monkeypatch.undo()
    assert load_checkpoint(path)["frames"] == 200
    assert load_checkpoint(previous_checkpoint_path(path))["frames"] == 100
    assert sorted(p.name for p in path.parent.iterdir()) == ["last.prev.pt", "last.pt"]
    stale = path.parent / ".last.pt.tmp999999999"  # a SIGKILLed writer's temp file
    stale.write_bytes(b"partial")
    save_checkpoint(_training_payload(400), path, keep_previous=True)
    assert not stale.exists()


@pytest.mark.parametrize("damage", ["truncated", "empty"])
def test_damaged_last_falls_back_to_previous(tmp_path, damage):
    """A truncated / empty last.pt: resume uses last.prev.pt and says so; without it, an error."""
    run = tmp_path / "run"
    last = run / "checkpoints" / "last.pt"
    save_checkpoint(_training_payload(100), last, keep_previous=True)
    save_checkpoint(_training_payload(200), last, keep_previous=True)
    blob = last.read_bytes()
    last.write_bytes(blob[: len(blob) // 3] if damage == "truncated" else b"")
    for spec in (run, last):
        with pytest.warns(UserWarning, match=r"last\.pt.*resuming from .*last\.prev\.pt"):
            file, data = load_training_checkpoint(spec)
        assert file.name == "last.prev.pt" and data["frames"] == 100
    previous_checkpoint_path(last).unlink()
    with pytest.raises(CorruptCheckpointError, match=r"last\.pt") as info:
        load_training_checkpoint(run)
    assert "\n" not in str(info.value)


def test_missing_last_uses_prev(tmp_path):
    """Killed between save_checkpoint's two renames: only last.prev.pt is left, and is used."""
    ck = tmp_path / "checkpoints"
    save_checkpoint(_training_payload(1), ck / "last.pt", keep_previous=True)
    save_checkpoint(_training_payload(2), ck / "last.pt", keep_previous=True)
    assert resolve_checkpoint_path(tmp_path).name == "last.pt"  # the older .prev.pt never wins
    assert (ck / "last.pt").stat().st_ino != (ck / "last.prev.pt").stat().st_ino
    (ck / "last.pt").unlink()
    assert resolve_checkpoint_path(tmp_path).name == "last.prev.pt"
    for spec in (tmp_path, ck / "last.pt"):
        with pytest.warns(UserWarning, match=r"resuming from the previous .*last\.prev\.pt"):
            file, data = load_training_checkpoint(spec)
        assert file.name == "last.prev.pt" and data["frames"] == 1


RUN_CONFIG = {
    "seed": 7,
    "algo": {
        "nstep": 3,
        "gamma": 0.95,
        "actor_tie_sides": True,
        "actor_mirror": True,
        "tau": 0.005,
    },
    "env": {"scenario": "ope", "timeout_is_terminal": False, "num_envs": 4},
    "train": {"frames": 100},
}
RUN_FACTS = {
    "nstep": 3,
    "seed": 7,
    "scenario": "ope",
    "gamma": 0.95,
    "timeout_is_terminal": False,
    "tie_sides": True,
    "mirror": True,
}
NO_FACTS = {
    "nstep": None,
    "seed": None,
    "scenario": None,
    "gamma": None,
    "timeout_is_terminal": None,
    "tie_sides": False,
    "mirror": False,
}


def test_run_facts_are_plain_fields():
    """run_facts reads the seven facts straight from their config keys; None where missing."""
    assert run_facts(RUN_CONFIG) == RUN_FACTS
    assert run_facts({}) == NO_FACTS
    assert run_facts({"seed": 1, "algo": {"nstep": 1}}) == {**NO_FACTS, "nstep": 1, "seed": 1}
    assert run_facts({"algo": {"gamma": 1}, "env": {"timeout_is_terminal": True}}) == {
        **NO_FACTS,
        "gamma": 1.0,
        "timeout_is_terminal": True,
    }
    # wrong types count as missing (a bool is no n, a string no seed)
    assert run_facts({"seed": "7", "algo": {"nstep": True}, "env": "dte"}) == NO_FACTS


def test_checkpoint_stores_run_facts_and_loads_them_safely(tmp_path):
    """actor_payload writes data["run"]; weights_only loading keeps it; old files fall back."""
    torch.manual_seed(1)
    data = actor_payload(make_actor(hidden=(8, 8)), [8, 8], RUN_CONFIG)
    assert data["run"] == RUN_FACTS
    path = save_checkpoint(data, tmp_path / "new.pt")
    loaded = load_checkpoint(path)  # weights_only=True
    assert loaded["run"] == RUN_FACTS and read_run_facts(loaded) == RUN_FACTS
    assert safe_load(path)["run"] == RUN_FACTS
    old = {k: v for k, v in data.items() if k != "run"}  # a file written before "run" existed
    old_loaded = load_checkpoint(save_checkpoint(old, tmp_path / "old.pt"))
    assert "run" not in old_loaded and read_run_facts(old_loaded) == RUN_FACTS
    assert read_run_facts({}) == NO_FACTS
    # the run entry wins over the config (it is what the writer meant)
    assert read_run_facts({"run": {**RUN_FACTS, "nstep": 6}, "config": RUN_CONFIG})["nstep"] == 6

"""Bad-input sweep, counted (issue 11 item 3): every entry point fed what a user could type.

Entry points: ``train.py`` / :func:`deepsea_rl.training.train`, ``evaluate.py`` /
:func:`deepsea_rl.evaluation.run_evaluation`, :func:`deepsea_rl.env.make_env` (and
``MiningEnv.step``), ``gym.make("DeepSeaMining-v0")`` (and its ``reset`` / ``step``),
:func:`deepsea_rl.dynamics.simulate`, :func:`deepsea_rl.policies.load_policy` and
``python -m deepsea_rl.compare``. Bad values: wrong types, NaN / inf, negative and zero sizes,
unknown names, empty lists, missing / corrupt / foreign files, a directory where a file is
expected (and a file where a directory is), policies that return NaN, the wrong shape, nothing,
or crash.

Handled means: the API raises a ``ValueError`` subclass (``CheckpointError``, ``PolicyError``,
``EvaluationError``, ``CompareError``) raised by deepsea_rl code (not from inside torch), whose
one-line message names the bad value; a CLI exits non-zero with one ``error:`` line (or Hydra's
own message for config-group errors) naming it and no traceback. A value that is silently
accepted fails the case (the training and evaluation loops are stubbed out to raise
``_Accepted`` instead of running, so a missed check costs no training time).

Count: every parametrised case below is one tried input (the test ids); a known unhandled
one would be marked ``xfail(strict=True)`` (none is, today). ``pytest tests/test_bad_input.py
-q`` prints ``N passed, M xfailed``: tried = N + M, handled = N.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
import traceback
import zipfile
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import gymnasium as gym
import pytest
import torch
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf
from tensordict.nn import TensorDictModuleBase
from tiny import TINY_AGENT, subprocess_env
from torch import nn

import deepsea_rl.evaluation.protocols as evaluation_module
import deepsea_rl.gym_env  # noqa: F401  (registers DeepSeaMining-v0)
import deepsea_rl.training as training_module
from deepsea_rl.agent import make_actor
from deepsea_rl.checkpoint import actor_payload, save_checkpoint
from deepsea_rl.dynamics import simulate
from deepsea_rl.env import make_env
from deepsea_rl.evaluation import run_evaluation
from deepsea_rl.evaluation.compare import main as compare_main
from deepsea_rl.policies import load_policy
from deepsea_rl.training import train

ROOT = Path(__file__).resolve().parent.parent
CONF = ROOT / "conf"
PACKAGE = ROOT / "deepsea_rl"
NAN, INF = float("nan"), float("inf")
CUDA = torch.cuda.is_available()

TRAIN_TINY = [  # the loop never runs here anyway
    *TINY_AGENT,
    "train.frames=320",
    "train.progress=false",
    "train.export=false",
    "++train.validate_every_frames=null",
]
EVAL_TINY = [
    "protocol=straight",
    "trials=1",
    "figures=false",
    "save_rollouts=false",
    "progress=false",
    "threads=1",
]


class _Accepted(Exception):
    """Raised instead of running the training / evaluation loop: the bad value got through."""


def _accepted(*args: Any, **kwargs: Any):
    raise _Accepted("the bad value was accepted (the run would have started)")


def _assert_named(err: BaseException, pattern: str) -> None:
    """A one-line message matching ``pattern``, raised by deepsea_rl code (not torch's)."""
    msg = str(err)
    assert "\n" not in msg.strip(), f"multi-line message: {msg!r}"
    assert re.search(pattern, msg), f"{pattern!r} not in {type(err).__name__}: {msg!r}"
    frames = traceback.extract_tb(err.__traceback__)
    origin = Path(frames[-1].filename).resolve()
    assert PACKAGE in origin.parents, f"raised in {origin}, not by deepsea_rl: {msg!r}"


# ------------------------------------------------------------------------------------ files
class _NanActor(nn.Module):
    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return torch.full((obs.shape[0], 4), float("nan"))


class _ThreeActions(nn.Module):
    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return torch.tanh(obs[:, :3])


class _FixedBatch(nn.Module):  # works for the loader's [1, 12] probe, fails on a real batch
    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return torch.tanh(obs.view(1, 12)[:, :4])


def _actor_data(hidden=(8, 8)) -> dict:
    torch.manual_seed(1)
    return actor_payload(make_actor(hidden=hidden), list(hidden), {"seed": 1, "algo": {"nstep": 1}})


def _metrics(nstep: int | None = 1) -> dict:
    return {
        "meta": {"nstep": nstep, "train_seed": 0, "seed": 0, "trials": 4, "protocols": []},
        "straight": {"deviation": 0.1, "average_speed": 0.8, "completion_rate": 1.0},
    }


@pytest.fixture(scope="module")
def files(tmp_path_factory) -> SimpleNamespace:
    """Bad files of every kind (and two valid evaluate.py output dirs for compare)."""
    d = tmp_path_factory.mktemp("bad_files")
    f = SimpleNamespace(root=d, missing=d / "nowhere.pt")
    f.garbage = d / "garbage.pt"
    f.garbage.write_bytes(b"not a checkpoint at all")
    f.empty = d / "empty.pt"
    f.empty.write_bytes(b"")
    f.dir_pt = d / "dir.pt"  # a directory where a file is expected (holds no checkpoint)
    f.dir_pt.mkdir()
    f.foreign = d / "foreign.pt"
    torch.save({"foo": 1, "bar": torch.zeros(2)}, f.foreign)
    f.tensor = d / "tensor.pt"
    torch.save(torch.zeros(3), f.tensor)
    f.yaml = d / "config.yaml"
    f.yaml.write_text("seed: 24\nalgo: {nstep: 5}\n")
    f.zip = d / "zip.pt"
    with zipfile.ZipFile(f.zip, "w") as z:
        z.writestr("notes.txt", "a zip, but no torch archive")
    good = save_checkpoint(_actor_data(), d / "good.pt")
    f.truncated = d / "truncated.pt"
    f.truncated.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    f.pickled = d / "pickled_module.pt"
    torch.save(make_actor(hidden=(8, 8)), f.pickled)
    data = _actor_data()
    data["actor_spec"]["hidden"] = [16, 16]
    f.mismatch = save_checkpoint(data, d / "mismatch.pt")
    data = _actor_data()
    data["actor_spec"]["hidden"] = "abc"
    f.badspec = save_checkpoint(data, d / "badspec.pt")
    data = _actor_data()
    data["actor_spec"]["mirror"] = "yes"
    f.badmirror = save_checkpoint(data, d / "badmirror.pt")
    data = _actor_data()
    data["actor_spec"] = [12, 4]
    f.listspec = save_checkpoint(data, d / "listspec.pt")
    data = _actor_data()
    data["format"] = "someone_else/3"
    f.format = save_checkpoint(data, d / "format.pt")
    data = _actor_data()
    data["actor"] = {k: torch.full_like(v, NAN) for k, v in data["actor"].items()}
    f.nan_weights = save_checkpoint(data, d / "nan_weights.pt")
    f.garbage_pt2 = d / "garbage.pt2"
    f.garbage_pt2.write_bytes(b"not an exported program")
    f.garbage_ts = d / "garbage.ts"
    f.garbage_ts.write_bytes(b"not torchscript")
    for name, module in (
        ("nan_actor", _NanActor()),
        ("three_actions", _ThreeActions()),
        ("fixed_batch", _FixedBatch()),
    ):
        path = d / f"{name}.ts"
        torch.jit.save(torch.jit.script(module), str(path))
        setattr(f, name, path)
    # compare inputs: evaluate.py output directories, good and bad
    f.run_ok = d / "eval_ok"
    f.run_ok.mkdir()
    (f.run_ok / "metrics.json").write_text(json.dumps(_metrics(1)))
    f.run_no_n = d / "eval_no_n"
    f.run_no_n.mkdir()
    (f.run_no_n / "metrics.json").write_text(json.dumps(_metrics(None)))
    f.no_metrics = d / "eval_empty"
    f.no_metrics.mkdir()
    bad = {
        "corrupt": '{"meta": {"nstep": 1',
        "list": "[1, 2, 3]",
        "meta_str": json.dumps({"meta": "n=5", "straight": {"deviation": 0.1}}),
        "foreign": json.dumps({"meta": {"nstep": 1}, "accuracy": 0.9}),
    }
    for name, text in bad.items():
        (d / f"eval_{name}").mkdir()
        (d / f"eval_{name}" / "metrics.json").write_text(text)
    (d / "eval_binary").mkdir()
    (d / "eval_binary" / "metrics.json").write_bytes(bytes(range(128, 256)))
    (d / "eval_dir" / "metrics.json").mkdir(parents=True)  # a directory named metrics.json
    f.out_file = d / "out_is_a_file"
    f.out_file.write_text("x")
    return f


# ------------------------------------------------------------------- API: direct calls
@dataclass
class Case:
    id: str
    call: Any  # callable(files) -> anything; must raise
    match: str  # regex the message must match (naming the bad value)
    exc: type[BaseException] = ValueError


def _step_mining(action: torch.Tensor):
    env = make_env("dte", num_envs=2, seed=0)
    td = env.reset()
    td["action"] = action
    return env.step(td)


def _step_gym(action: Any):
    env = gym.make("DeepSeaMining-v0", max_steps=20)
    env.reset(seed=0)
    return env.step(action)


class _PolicyMaking(TensorDictModuleBase):
    """A policy writing ``make(obs)`` as its action (or raising / writing nothing)."""

    def __init__(self, make) -> None:
        super().__init__()
        self.make = make
        self.in_keys, self.out_keys = ["observation"], ["action"]
        self.policy_info = {"name": "bad_policy"}

    def forward(self, td):
        action = self.make(td.get("observation"))
        if action is not None:
            td.set("action", action)
        return td


def _raise(obs):
    raise RuntimeError("the policy's own bug")


API_CASES = [
    # make_env / EnvConfig: types, NaN / inf, negative and zero sizes, unknown names
    Case("make_env-scenario-unknown", lambda f: make_env("lunar"), r"scenario 'lunar'"),
    Case("make_env-scenario-int", lambda f: make_env(3), r"scenario 3"),
    Case("make_env-num_envs-0", lambda f: make_env(num_envs=0), r"num_envs.*got 0"),
    Case("make_env-num_envs-neg", lambda f: make_env(num_envs=-1), r"num_envs.*got -1"),
    Case("make_env-num_envs-float", lambda f: make_env(num_envs=2.5), r"num_envs.*got 2\.5"),
    Case("make_env-num_envs-str", lambda f: make_env(num_envs="4"), r"num_envs.*got '4'"),
    Case("make_env-max_steps-0", lambda f: make_env(num_envs=2, max_steps=0), r"max_steps.*0"),
    Case(
        "make_env-max_steps-nan", lambda f: make_env(num_envs=2, max_steps=NAN), r"max_steps.*nan"
    ),
    Case(
        "make_env-detection-inf",
        lambda f: make_env(num_envs=2, detection_radius=INF),
        r"detection_radius.*inf",
    ),
    Case("make_env-noise-nan", lambda f: make_env(num_envs=2, noise={"mu": NAN}), r"mu.*nan"),
    Case("make_env-noise-neg", lambda f: make_env(num_envs=2, noise={"mu": -1}), r"mu.*-1"),
    Case("make_env-noise-str", lambda f: make_env(num_envs=2, noise={"mu": "0.5"}), r"mu.*'0.5'"),
    Case(
        "make_env-noise-enabled-str",
        lambda f: make_env(num_envs=2, noise={"enabled": "yes"}),
        r"enabled.*'yes'",
    ),
    Case("make_env-noise-list", lambda f: make_env(num_envs=2, noise=[1, 2]), r"noise.*\[1, 2\]"),
    Case("make_env-robot-mass-0", lambda f: make_env(num_envs=2, robot={"mass": 0}), r"mass.*0"),
    Case(
        "make_env-robot-mass-inf", lambda f: make_env(num_envs=2, robot={"mass": INF}), r"mass.*inf"
    ),
    Case(
        "make_env-robot-substeps-0",
        lambda f: make_env(num_envs=2, robot={"substeps": 0}),
        r"substeps.*0",
    ),
    Case(
        "make_env-robot-xi-nan", lambda f: make_env(num_envs=2, robot={"xi_low": NAN}), r"xi.*nan"
    ),
    Case(
        "make_env-robot-xi-str", lambda f: make_env(num_envs=2, robot={"xi_low": "a"}), r"xi.*'a'"
    ),
    Case(
        "make_env-soil-cohesion-neg",
        lambda f: make_env(num_envs=2, soil={"cohesion": -1}),
        r"cohesion.*-1",
    ),
    Case(
        "make_env-soil-friction-90",
        lambda f: make_env(num_envs=2, soil={"friction_angle_deg": 90}),
        r"friction_angle_deg.*90",
    ),
    Case("make_env-soil-unknown", lambda f: make_env(num_envs=2, soil={"bogus": 1}), r"'bogus'"),
    Case("make_env-reward-k1-inf", lambda f: make_env(num_envs=2, reward={"k1": INF}), r"k1.*inf"),
    Case(
        "make_env-reward-goal-nan",
        lambda f: make_env(num_envs=2, reward={"goal_reward": NAN}),
        r"goal_reward.*nan",
    ),
    Case(
        "make_env-reward-eps-zero",
        lambda f: make_env(num_envs=2, reward={"eps1": 0, "eps2": 0}),
        r"eps1 \+ eps2.*0 \+ 0",
    ),
    Case(
        "make_env-reward-eps-underflows-float32",
        lambda f: make_env(num_envs=2, reward={"eps1": 4e-231, "eps2": 0}),
        r"eps1 \+ eps2.*4e-231 \+ 0",
    ),
    Case(
        "make_env-reward-eps-huge",
        lambda f: make_env(num_envs=2, reward={"eps3": 1e300}),
        r"eps3.*1e\+300",
    ),
    Case(
        "make_env-obstacles-neg",
        lambda f: make_env(num_envs=2, scenarios={"num_obstacles": -1}),
        r"num_obstacles.*-1",
    ),
    Case(
        "make_env-obstacle_radius-empty",
        lambda f: make_env(num_envs=2, scenarios={"obstacle_radius": []}),
        r"obstacle_radius.*\[\]",
    ),
    Case(
        "make_env-obstacle_radius-nan",
        lambda f: make_env(num_envs=2, scenarios={"obstacle_radius": [NAN, 1]}),
        r"obstacle_radius.*nan",
    ),
    Case(
        "make_env-heading-triple",
        lambda f: make_env(num_envs=2, scenarios={"start_heading_deg": [1, 2, 3]}),
        r"start_heading_deg.*\[1, 2, 3\]",
    ),
    Case(
        "make_env-ope_probability-str",
        lambda f: make_env(num_envs=2, scenarios={"ope_probability": "x"}),
        r"ope_probability.*'x'",
    ),
    Case(
        "make_env-target_distance-0",
        lambda f: make_env(num_envs=2, scenarios={"target_distance": 0}),
        r"target_distance.*0",
    ),
    Case("make_env-unknown-field", lambda f: make_env(num_envs=2, bogus=1), r"'bogus'"),
    Case("make_env-seed-str", lambda f: make_env(num_envs=2, seed="abc"), r"seed.*'abc'"),
    Case("make_env-seed-nan", lambda f: make_env(num_envs=2, seed=NAN), r"seed.*nan"),
    Case("make_env-seed-neg", lambda f: make_env(num_envs=2, seed=-1), r"seed.*-1"),
    Case("make_env-device-unknown", lambda f: make_env(num_envs=2, device="tpu"), r"'tpu'"),
    pytest.param(
        Case(
            "make_env-device-cuda", lambda f: make_env(num_envs=2, device="cuda"), r"'cuda'.*CUDA"
        ),
        marks=pytest.mark.skipif(CUDA, reason="CUDA is available here"),
    ),
    Case(
        "make_env-timeout-int",
        lambda f: make_env(num_envs=2, timeout_is_terminal=1),
        r"timeout_is_terminal.*1",
    ),
    # MiningEnv.step
    Case("MiningEnv.step-nan", lambda f: _step_mining(torch.full((2, 4), NAN)), r"non-finite.*nan"),
    Case("MiningEnv.step-inf", lambda f: _step_mining(torch.full((2, 4), INF)), r"non-finite.*inf"),
    Case("MiningEnv.step-3-actions", lambda f: _step_mining(torch.zeros(2, 3)), r"shape.*\(2, 3\)"),
    # gym.make("DeepSeaMining-v0") and its reset / step
    Case("gym-scenario-unknown", lambda f: gym.make("DeepSeaMining-v0", scenario="x"), r"'x'"),
    Case("gym-num_envs-4", lambda f: gym.make("DeepSeaMining-v0", num_envs=4), r"num_envs=4"),
    Case(
        "gym-render-human", lambda f: gym.make("DeepSeaMining-v0", render_mode="human"), r"'human'"
    ),
    Case("gym-noise-nan", lambda f: gym.make("DeepSeaMining-v0", noise={"mu": NAN}), r"mu.*nan"),
    Case("gym-noise-str", lambda f: gym.make("DeepSeaMining-v0", noise="none"), r"noise.*'none'"),
    Case("gym-unknown-kwarg", lambda f: gym.make("DeepSeaMining-v0", bogus=1), r"'bogus'"),
    Case(
        "gym-max_steps-neg", lambda f: gym.make("DeepSeaMining-v0", max_steps=-5), r"max_steps.*-5"
    ),
    Case("gym-config-list", lambda f: gym.make("DeepSeaMining-v0", config=[1]), r"\[1\]"),
    Case("gym-step-nan", lambda f: _step_gym([NAN, 0, 0, 0]), r"non-finite.*nan"),
    Case("gym-step-3-values", lambda f: _step_gym([0, 0, 0]), r"shape \(3,\)"),
    Case("gym-step-str", lambda f: _step_gym("abcd"), r"'abcd'"),
    Case("gym-step-none", lambda f: _step_gym(None), r"4 values"),
    Case(
        "gym-reset-seed-str", lambda f: gym.make("DeepSeaMining-v0").reset(seed="a"), r"seed.*'a'"
    ),
    Case("gym-reset-seed-neg", lambda f: gym.make("DeepSeaMining-v0").reset(seed=-1), r"seed.*-1"),
    Case(
        "gym-reset-options",
        lambda f: gym.make("DeepSeaMining-v0").reset(options={"layout": 1}),
        r"'layout'",
    ),
    # simulate
    Case("simulate-nan", lambda f: simulate(torch.tensor([[NAN, 0, 0, 0]]), 1.0), r"NaN or inf"),
    Case("simulate-inf", lambda f: simulate(torch.tensor([[INF, 0, 0, 0]]), 1.0), r"NaN or inf"),
    Case("simulate-shape-1d", lambda f: simulate(torch.zeros(4), 1.0), r"shape.*\(4,\)"),
    Case("simulate-shape-3", lambda f: simulate(torch.zeros(1, 3), 1.0), r"shape.*\(1, 3\)"),
    Case("simulate-empty-batch", lambda f: simulate(torch.zeros(0, 4), 1.0), r"\(0, 4\)"),
    Case("simulate-str", lambda f: simulate("fast", 1.0), r"'fast'"),
    Case(
        "simulate-complex",
        lambda f: simulate(torch.zeros(1, 4, dtype=torch.complex64), 1.0),
        r"complex64",
    ),
    Case("simulate-seconds-0", lambda f: simulate(torch.zeros(1, 4), 0), r"seconds.*got 0"),
    Case("simulate-seconds-neg", lambda f: simulate(torch.zeros(1, 4), -1), r"seconds.*-1"),
    Case("simulate-seconds-nan", lambda f: simulate(torch.zeros(1, 4), NAN), r"seconds.*nan"),
    Case("simulate-seconds-inf", lambda f: simulate(torch.zeros(1, 4), INF), r"seconds.*inf"),
    Case("simulate-seconds-str", lambda f: simulate(torch.zeros(1, 4), "1"), r"seconds.*'1'"),
    Case(
        "simulate-params-dict",
        lambda f: simulate(torch.zeros(1, 4), 1.0, params={"robot": {}}),
        r"params.*dict",
    ),
    Case(
        "simulate-substeps-neg",
        lambda f: simulate(torch.zeros(1, 4), 1.0, explicit_substeps=-1),
        r"explicit_substeps.*-1",
    ),
    Case(
        "simulate-substeps-float",
        lambda f: simulate(torch.zeros(1, 4), 1.0, explicit_substeps=2.5),
        r"explicit_substeps.*2\.5",
    ),
    Case("simulate-seed-str", lambda f: simulate(torch.zeros(1, 4), 1.0, seed="x"), r"seed.*'x'"),
    Case("simulate-seed-nan", lambda f: simulate(torch.zeros(1, 4), 1.0, seed=NAN), r"seed.*nan"),
    # load_policy: names, specs, files
    Case("load_policy-unknown-name", lambda f: load_policy("bogus"), r"'bogus'"),
    Case("load_policy-empty-name", lambda f: load_policy(""), r"got ''"),
    Case("load_policy-int", lambda f: load_policy(3), r"got 3"),
    Case("load_policy-none", lambda f: load_policy(None), r"got None"),
    Case("load_policy-empty-list", lambda f: load_policy([]), r"got \[\]"),
    Case("load_policy-missing", lambda f: load_policy(str(f.missing)), r"nowhere\.pt"),
    Case("load_policy-garbage", lambda f: load_policy(str(f.garbage)), r"garbage\.pt"),
    Case("load_policy-empty-file", lambda f: load_policy(str(f.empty)), r"empty\.pt.*0 bytes"),
    Case("load_policy-truncated", lambda f: load_policy(str(f.truncated)), r"truncated\.pt"),
    Case("load_policy-directory", lambda f: load_policy(str(f.dir_pt)), r"dir\.pt.*no checkpoint"),
    Case("load_policy-foreign-dict", lambda f: load_policy(str(f.foreign)), r"foreign\.pt.*dict"),
    Case("load_policy-tensor", lambda f: load_policy(str(f.tensor)), r"tensor\.pt.*Tensor"),
    Case("load_policy-yaml", lambda f: load_policy(str(f.yaml)), r"config\.yaml"),
    Case("load_policy-zip", lambda f: load_policy(str(f.zip)), r"zip\.pt"),
    Case(
        "load_policy-pickled-module",
        lambda f: load_policy(str(f.pickled)),
        r"pickled_module\.pt.*pickled",
    ),
    Case("load_policy-spec-mismatch", lambda f: load_policy(str(f.mismatch)), r"mismatch\.pt.*16"),
    Case("load_policy-spec-str", lambda f: load_policy(str(f.badspec)), r"badspec\.pt.*'abc'"),
    Case(
        "load_policy-spec-mirror",
        lambda f: load_policy(str(f.badmirror)),
        r"badmirror\.pt.*actor_spec\.mirror='yes' is not true, false or",
    ),
    Case("load_policy-spec-list", lambda f: load_policy(str(f.listspec)), r"listspec\.pt.*\[12"),
    Case("load_policy-format", lambda f: load_policy(str(f.format)), r"'someone_else/3'"),
    Case("load_policy-garbage-pt2", lambda f: load_policy(str(f.garbage_pt2)), r"garbage\.pt2"),
    Case("load_policy-garbage-ts", lambda f: load_policy(str(f.garbage_ts)), r"garbage\.ts"),
    Case(
        "load_policy-ts-3-actions",
        lambda f: load_policy(str(f.three_actions)),
        r"three_actions\.ts.*\(1, 3\)",
    ),
    Case("load_policy-no-name", lambda f: load_policy({"path": "x.pt"}), r"no 'name'"),
    Case("load_policy-checkpoint-no-path", lambda f: load_policy({"name": "checkpoint"}), r"PATH"),
    Case(
        "load_policy-straight-nan",
        lambda f: load_policy({"name": "straight", "value": NAN}),
        r"nan",
    ),
    Case(
        "load_policy-straight-2", lambda f: load_policy({"name": "straight", "value": 2}), r"2\.0"
    ),
    Case(
        "load_policy-straight-empty",
        lambda f: load_policy({"name": "straight", "value": []}),
        r"\[\]",
    ),
    Case(
        "load_policy-straight-str",
        lambda f: load_policy({"name": "straight", "value": "fast"}),
        r"'fast'",
    ),
    Case(
        "load_policy-straight-unknown-option",
        lambda f: load_policy({"name": "straight", "speed": 1}),
        r"'speed'",
    ),
    Case(
        "load_policy-classical-unknown-gain",
        lambda f: load_policy({"name": "classical", "k_heading": 1.0}),
        r"'k_heading'",
    ),
    Case(
        "load_policy-classical-gain-nan",
        lambda f: load_policy({"name": "classical", "heading_kp": NAN}),
        r"heading_kp.*nan",
    ),
    Case(
        "load_policy-allow_unsafe-str",
        lambda f: load_policy({"name": "checkpoint", "path": "x.pt", "allow_unsafe": "yes"}),
        r"allow_unsafe.*'yes'",
    ),
]


@pytest.mark.parametrize("case", API_CASES, ids=lambda c: c.id if isinstance(c, Case) else str(c))
def test_api(case: Case, files):
    with pytest.raises(case.exc) as info:
        case.call(files)
    _assert_named(info.value, case.match)


# ----------------------------------------------------------- train(): composed Hydra configs
def _fmt(text: str, files: SimpleNamespace) -> str:
    return text.format(**vars(files))


TRAIN_CASES = [  # (overrides, pattern); {name} = a file of the `files` fixture
    ("algo.nstep=abc", r"algo\.nstep.*'abc'"),
    ("algo.nstep=2.5", r"algo\.nstep.*2\.5"),
    ("algo.gamma=nan", r"algo\.gamma.*nan"),
    ("algo.gamma=1.5", r"algo\.gamma.*1\.5"),
    ("algo.tau=0", r"algo\.tau.*0"),
    ("algo.actor_lr=-1", r"algo\.actor_lr.*-1"),
    ("algo.critic_lr=inf", r"algo\.critic_lr.*inf"),
    ("algo.batch_size=0", r"algo\.batch_size.*0"),
    ("algo.buffer_size=-5", r"algo\.buffer_size.*-5"),
    ("algo.num_envs=0", r"algo\.num_envs.*0"),
    ("algo.actor_hidden=[0]", r"algo\.actor_hidden.*\[0\]"),
    ("algo.critic_hidden=abc", r"algo\.critic_hidden.*'abc'"),
    ("algo.device=tpu", r"algo\.device.*'tpu'"),
    ("algo.matmul_precision=ultra", r"'ultra'"),
    ("algo.update_impl=turbo", r"'turbo'"),
    ("algo.env_compile_step=maybe", r"env_compile_step.*'maybe'"),
    ("algo.exploration_decay=nan", r"decay_base=nan"),
    ("algo.exploration_decay_every=0", r"decay_every=0"),
    ("algo.warmup_frames=-1", r"algo\.warmup_frames.*-1"),
    ("algo.updates_per_frame=nan", r"algo\.updates_per_frame.*nan"),
    ("algo.policy_noise=inf", r"algo\.policy_noise.*inf"),
    ("train.frames=0", r"train\.frames.*0"),
    ("train.frames=abc", r"train\.frames.*'abc'"),
    ("train.episodes=-3", r"train\.episodes.*-3"),
    ("train.frames=null,train.max_minutes=nan", r"train\.max_minutes.*nan"),
    ("train.log_every_frames=0", r"train\.log_every_frames.*0"),
    ("train.checkpoint_every_frames=-1", r"checkpoint_every_frames.*-1"),
    ("train.checkpoint_every_minutes=nan", r"checkpoint_every_minutes.*nan"),
    ("train.validate_every_frames=64,train.validation.roe=-1", r"validation\.roe.*-1"),
    ("seed=abc", r"seed.*'abc'"),
    ("seed=1.5", r"seed.*1\.5"),
    ("noise.mu=nan", r"mu.*nan"),
    ("noise.mu=-0.1", r"mu.*-0\.1"),
    ("reward.k1=inf", r"k1.*inf"),
    ("reward.eps1=0,reward.eps2=0", r"eps1 \+ eps2"),
    ("robot.mass=0", r"mass.*0"),
    ("robot.xi_low=abc", r"xi_low.*'abc'"),
    ("soil.cohesion=-1", r"cohesion.*-1"),
    ("soil.friction_angle_deg=90", r"friction_angle_deg.*90"),
    ("env.max_steps=0", r"max_steps.*0"),
    ("env.scenario=lunar", r"'lunar'"),
    ("env.scenarios.num_obstacles=-1", r"num_obstacles.*-1"),
    ("env.scenarios.obstacle_radius=[]", r"obstacle_radius.*\[\]"),
    ("env.scenarios.ope_probability=abc", r"ope_probability.*'abc'"),
    ("env.detection_radius=-1", r"detection_radius.*-1"),
    ("+env.bogus=1", r"'bogus'"),
    ("logger.backend=bogus", r"'bogus'"),
    ("logger=wandb,logger.mode=sometimes", r"'sometimes'"),
    ("resume={missing}", r"nowhere\.pt.*does not exist"),
    ("resume={garbage}", r"garbage\.pt.*could not be read"),
    ("resume={empty}", r"empty\.pt.*0 bytes"),
    ("resume={truncated}", r"truncated\.pt"),
    ("resume={dir_pt}", r"dir\.pt.*no checkpoint"),
    ("resume={foreign}", r"foreign\.pt"),
    ("resume={yaml}", r"config\.yaml"),
    ("resume={pickled}", r"pickled_module\.pt.*pickled"),
    ("resume={format}", r"format\.pt.*'someone_else/3'"),
    ("resume={root}/good.pt", r"good\.pt.*only an actor"),
    ("resume={garbage},allow_unsafe=yes", r"allow_unsafe.*'yes'"),
    pytest.param(
        "algo.device=cuda",
        r"CUDA is not available",
        marks=pytest.mark.skipif(CUDA, reason="CUDA is available here"),
    ),
    # keys validate_config checks since the first sweep found them unhandled
    ("algo.actor_hidden=[]", r"actor_hidden"),
    ("algo.loss_function=l7", r"loss_function.*'l7'"),
    ("algo.num_threads=-1", r"num_threads.*-1"),
    ("algo.num_threads=0", r"num_threads.*0"),
    ("algo.sample_chunk=0", r"sample_chunk.*0"),
    ("train.rate_window=0", r"rate_window.*0"),
    ("train.rate_window=-1", r"rate_window.*-1"),
    ("train.trajectory_every=-1", r"trajectory_every"),
    ("train.validate_every_frames=-5", r"validate_every_frames.*-5"),
    ("train.progress=maybe", r"progress.*'maybe'"),
    ("train.save_buffer=maybe", r"save_buffer.*'maybe'"),
    ("train.deploy_throttle=maybe", r"deploy_throttle.*'maybe'"),
    ("train.deploy_balance_bearing=[0.5]", r"deploy_balance_bearing.*\[0.5\]"),
]


@pytest.mark.parametrize(("overrides", "pattern"), TRAIN_CASES)
def test_train(overrides: str, pattern: str, files, tmp_path, monkeypatch):
    """``train(cfg)`` on a composed config raises a named ValueError / CheckpointError."""
    monkeypatch.setattr(training_module, "make_collector", _accepted)
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose("config", overrides=[*TRAIN_TINY, *_fmt(overrides, files).split(",")])
    with pytest.raises(ValueError) as info:
        train(cfg, run_dir=tmp_path)
    _assert_named(info.value, pattern)


# ------------------------------------------------- run_evaluation(): composed evaluate.yaml
EVAL_CASES = [  # (overrides, pattern); policy=straight unless a policy / checkpoint is given
    ("trials=0", r"trials.*got 0"),
    ("trials=-1", r"trials.*-1"),
    ("trials=abc", r"trials.*'abc'"),
    ("trials=nan", r"trials.*nan"),
    ("trials=2.5", r"trials.*2\.5"),
    ("trials=true", r"trials.*True"),
    ("seed=abc", r"seed.*'abc'"),
    ("seed=1.5", r"seed.*1\.5"),
    ("protocol=bogus", r"'bogus'"),
    ("protocol=[]", r"protocol \[\] names no protocol"),
    ("protocol=''", r"protocol '' names no protocol"),
    ("protocol=123", r"protocol.*123"),
    ("test.directions_deg=[]", r"directions_deg"),
    ("test.directions_deg=[nan]", r"directions_deg.*nan"),
    ("test.directions_deg=abc", r"directions_deg.*'abc'"),
    ("test.max_batch=0", r"max_batch.*0"),
    ("test.env_compile=maybe", r"env_compile.*'maybe'"),
    ("deploy_throttle=true", r"deploy_throttle=True.*policy='straight'"),
    ("checkpoint={root}/good.pt,deploy_throttle=maybe", r"deploy_throttle.*'maybe'"),
    ("checkpoint={root}/good.pt,deploy_throttle=fast", r"true, false or balanced.*'fast'"),
    ("test.position_jitter=nan", r"position_jitter.*nan"),
    ("test.heading_jitter_deg=-1", r"heading_jitter_deg.*-1"),
    ("test.repeat_runs=0", r"repeat_runs.*0"),
    ("test.steps_per_100m=0", r"steps_per_100m.*0"),
    ("+test.bogus=1", r"'bogus'"),
    ("env.noise.mu=nan", r"mu.*nan"),
    ("env.noise.mu=abc", r"mu.*'abc'"),
    ("env.soil.random_resistance=maybe", r"random_resistance.*'maybe'"),
    ("+env.noise.nearest_by_true_distance=maybe", r"nearest_by_true_distance.*'maybe'"),
    ("+env.scenarios.ope_from_origin=maybe", r"ope_from_origin.*'maybe'"),
    ("+env.max_steps=0", r"max_steps.*0"),
    ("+env.reward.k1=-1", r"k1.*-1"),
    ("checkpoint={missing}", r"nowhere\.pt.*does not exist"),
    ("checkpoint={root}", r"holds no checkpoint"),
    ("checkpoint={dir_pt}", r"dir\.pt.*holds no checkpoint"),
    ("checkpoint={garbage}", r"garbage\.pt"),
    ("checkpoint={empty}", r"empty\.pt.*0 bytes"),
    ("checkpoint={truncated}", r"truncated\.pt"),
    ("checkpoint={foreign}", r"foreign\.pt"),
    ("checkpoint={zip}", r"zip\.pt"),
    ("checkpoint={garbage_pt2}", r"garbage\.pt2"),
    ("checkpoint={garbage_ts}", r"garbage\.ts"),
    ("checkpoint={three_actions}", r"three_actions\.ts.*\(1, 3\)"),
    ("checkpoint={pickled}", r"pickled_module\.pt.*allow_unsafe"),
    ("checkpoint={mismatch}", r"mismatch\.pt"),
    ("checkpoint={format}", r"'someone_else/3'"),
    ("checkpoint={garbage},allow_unsafe=yes", r"allow_unsafe.*'yes'"),
    ("policy=checkpoint", r"no policy to evaluate"),
    ("policy=straight,checkpoint={garbage}", r"garbage\.pt.*together with policy='straight'"),
    ("policy.value=nan", r"nan"),
    ("policy.value=2", r"2\.0"),
    ("policy.value=abc", r"'abc'"),
    ("+policy.bogus=1", r"'bogus'"),
    ("policy=classical,+policy.bogus_gain=1", r"'bogus_gain'"),
    ("policy=classical,policy.heading_kp=nan", r"heading_kp.*nan"),
    ("device=tpu", r"'tpu'"),
    pytest.param(
        "device=cuda", r"CUDA", marks=pytest.mark.skipif(CUDA, reason="CUDA is available here")
    ),
    ("threads=0", r"threads.*0"),
    ("threads=-1", r"threads.*-1"),
    ("threads=abc", r"threads.*'abc'"),
    ("figures=maybe", r"figures.*'maybe'"),
    ("save_rollouts=2", r"save_rollouts.*2"),
]


def _eval_cfg(overrides: list[str]) -> dict:
    if not any(o.startswith(("policy=", "checkpoint=")) for o in overrides):
        overrides = ["policy=straight", *overrides]
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose("evaluate", overrides=[*EVAL_TINY, *overrides])
    return OmegaConf.to_container(cfg, resolve=True)


@pytest.mark.parametrize(("overrides", "pattern"), EVAL_CASES)
def test_evaluate(overrides: str, pattern: str, files, tmp_path, monkeypatch):
    """``run_evaluation`` (what evaluate.py runs) raises a named ValueError subclass."""
    monkeypatch.setattr(evaluation_module, "evaluate", _accepted)
    cfg = _eval_cfg(_fmt(overrides, files).split(","))
    with pytest.raises(ValueError) as info:
        run_evaluation(cfg, tmp_path)
    _assert_named(info.value, pattern)


POLICY_OUTPUT_CASES = [  # (id, policy module or checkpoint, pattern): the real rollout runs
    ("nan-action", _PolicyMaking(lambda o: torch.full((o.shape[0], 4), NAN)), r"non-finite"),
    ("inf-action", _PolicyMaking(lambda o: torch.full((o.shape[0], 4), INF)), r"non-finite"),
    ("3-actions", _PolicyMaking(lambda o: o[:, :3]), r"shape \(2, 3\), expected \(2, 4\)"),
    ("unbatched-action", _PolicyMaking(lambda o: torch.zeros(4)), r"failed at step 0"),
    ("no-action", _PolicyMaking(lambda o: None), r"wrote no 'action'"),
    ("raises", _PolicyMaking(_raise), r"failed at step 0.*RuntimeError.*own bug"),
    ("nan-weights-checkpoint", "{nan_weights}", r"'checkpoint' produced a non-finite action"),
    ("nan-torchscript", "{nan_actor}", r"'nan_actor' produced a non-finite action"),
    ("fixed-batch-torchscript", "{fixed_batch}", r"'fixed_batch' failed at step 0"),
]


@pytest.mark.parametrize(
    ("policy", "pattern"),
    [c[1:] for c in POLICY_OUTPUT_CASES],
    ids=[c[0] for c in POLICY_OUTPUT_CASES],
)
def test_evaluate_bad_policy_output(policy, pattern: str, files, tmp_path):
    """A policy returning NaN, the wrong shape or nothing, or crashing: a named EvaluationError."""
    if isinstance(policy, str):
        cfg, module = _eval_cfg([f"checkpoint={_fmt(policy, files)}", "trials=2"]), None
    else:
        cfg, module = _eval_cfg(["trials=2"]), policy
    with pytest.raises(evaluation_module.EvaluationError) as info:
        run_evaluation(cfg, tmp_path, policy=module)
    _assert_named(info.value, pattern)


# --------------------------------------------------------- python -m deepsea_rl.compare
COMPARE_CASES = [  # (argv; {name} = files; pattern of the one error line)
    ("{missing} --out {root}/c", r"nowhere\.pt.*no metrics\.json"),
    ("{no_metrics} --out {root}/c", r"eval_empty.*no metrics\.json"),
    ("{root}/eval_dir --out {root}/c", r"eval_dir.*no metrics\.json"),
    ("{root}/eval_corrupt --out {root}/c", r"eval_corrupt.*not valid JSON"),
    ("{root}/eval_binary --out {root}/c", r"eval_binary.*not valid JSON"),
    ("{root}/eval_list --out {root}/c", r"eval_list.*not an evaluate\.py metrics\.json.*list"),
    ("{root}/eval_meta_str --out {root}/c", r"eval_meta_str.*not an evaluate\.py metrics"),
    ("{root}/eval_foreign --out {root}/c", r"eval_foreign.*none of the compared metrics"),
    ("{run_no_n} --out {root}/c", r"eval_no_n.*no n-step"),
    ("{run_ok} --out {root}/c --reps 0", r"--reps must be >= 1, got 0"),
    ("{run_ok} --out {root}/c --reps -5", r"--reps must be >= 1, got -5"),
    ("{run_ok} --out {root}/c --reps abc", r"--reps: invalid int value: 'abc'"),
    ("{run_ok} --out {root}/c --seed 1.5", r"--seed: invalid int value: '1\.5'"),
    ("{run_ok} --out {root}/c --labels 1,5", r"--labels has 2 items for 1 run"),
    ("{run_ok} --out {root}/c --baseline 7", r"baseline '7' is not one of the labels"),
    ("{run_ok} --out {out_file}", r"out_is_a_file.*not a directory"),
    ("{run_ok}", r"required: --out"),
    ("--out {root}/c", r"required: dirs"),
]


@pytest.mark.parametrize(("argv", "pattern"), COMPARE_CASES)
def test_compare(argv: str, pattern: str, files, capsys):
    """``deepsea_rl.compare.main``: exit status 2, one ``error:`` line naming the value."""
    try:
        status = compare_main(_fmt(argv, files).split())
    except SystemExit as exit_:  # argparse's own errors
        status = exit_.code
    err = capsys.readouterr().err
    assert status == 2, err
    lines = [line for line in err.splitlines() if "error:" in line]
    assert len(lines) == 1 and re.search(pattern, lines[0]), err
    assert "Traceback" not in err


# --------------------------------------------------------------- true CLIs (subprocesses)
CLI_CASES = [  # (script, args, exit status, pattern); 2 = our error line, 1 = Hydra's own
    ("train.py", "algo.nstep=0", 2, r"^error: algo\.nstep must be an integer >= 1.*got 0$"),
    ("train.py", "noise.mu=nan", 2, r"^error: .*NoiseConfig\.mu.*got nan$"),
    ("train.py", "resume={garbage}", 2, r"^error: checkpoint '.*garbage\.pt' could not be read"),
    ("train.py", "env=lunar", 1, r"Could not find 'env/lunar'"),
    ("evaluate.py", "checkpoint={missing}", 2, r"^error: checkpoint '.*nowhere\.pt' does not"),
    ("evaluate.py", "checkpoint={dir_pt}", 2, r"^error: run directory '.*dir\.pt' holds no"),
    ("evaluate.py", "checkpoint={nan_actor}", 2, r"^error: policy 'nan_actor' produced a non-f"),
    ("evaluate.py", "policy=straight trials=0", 2, r"^error: trials must be an integer >= 1"),
    ("evaluate.py", "policy=bogus", 1, r"Could not find 'policy/bogus'"),
    ("-m deepsea_rl.compare", "{missing} --out {root}/c", 2, r"^error: '.*nowhere\.pt' has no"),
]


def _cli_env() -> dict[str, str]:
    """:func:`tiny.subprocess_env` with wandb disabled."""
    env = subprocess_env()
    env["WANDB_MODE"] = "disabled"
    return env


@pytest.mark.parametrize(("script", "args", "status", "pattern"), CLI_CASES)
def test_cli(script: str, args: str, status: int, pattern: str, files, tmp_path):
    """The real command line: non-zero exit, a line naming the bad value, no traceback."""
    cmd = [sys.executable, *script.split()] if script.startswith("-m") else [sys.executable]
    if not script.startswith("-m"):
        cmd.append(str(ROOT / script))
    cmd += {"train.py": TRAIN_TINY, "evaluate.py": EVAL_TINY}.get(script, [])
    cmd += _fmt(args, files).split()  # after the tiny settings: the bad value wins
    if not script.startswith("-m"):
        cmd.append(f"hydra.run.dir={tmp_path / 'out'}")
    proc = subprocess.run(
        cmd, cwd=tmp_path, env=_cli_env(), capture_output=True, text=True, timeout=300
    )
    err = proc.stderr
    assert proc.returncode == status, (proc.returncode, err[-2000:])
    assert "Traceback" not in err, err[-3000:]
    assert any(re.search(pattern, line) for line in err.splitlines()), err[-2000:]
    if status == 2:
        assert len([line for line in err.splitlines() if line.startswith("error:")]) == 1, err


def test_every_entry_point_is_swept():
    """The sweep covers each entry point with several cases (the count the issue asks for)."""
    ids = [c.values[0].id if hasattr(c, "values") else c.id for c in API_CASES]
    for prefix in ("make_env", "MiningEnv.step", "gym", "simulate", "load_policy"):
        assert sum(i.startswith(prefix) for i in ids) >= 3, prefix
    assert len(TRAIN_CASES) >= 40 and len(EVAL_CASES) >= 40 and len(COMPARE_CASES) >= 10
    assert {c[0] for c in CLI_CASES} == {"train.py", "evaluate.py", "-m deepsea_rl.compare"}

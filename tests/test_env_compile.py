"""``MiningEnv(compile_step=...)``: when the env step is compiled, and no host sync in the step.

``torch.compile`` itself is replaced by a stand-in here (a real compile takes 10-100 s); the
compiled step's speed and numerics are measured by ``bench/env_throughput.py``.
"""

from __future__ import annotations

import ast
import inspect
import textwrap

import pytest
import torch

from deepsea_rl import dynamics, observation, rewards
from deepsea_rl import env as env_module
from deepsea_rl.config import EnvConfig
from deepsea_rl.env import MiningEnv

torch.set_num_threads(1)

HOST_CALLS = {"bool", "int", "float", "item", "tolist", "numpy", "cpu", "nonzero"}
STEP_PATH = [
    MiningEnv._step,
    MiningEnv._run_transition,
    MiningEnv._info,
    MiningEnv._draw_sensor_noise,
    MiningEnv._current_target,
    env_module.transition,
    env_module.observe,
    env_module.true_geometry,
    dynamics.control_step,
    dynamics.substep,
    dynamics.slip_and_derivative,
    dynamics.traction_and_derivative,
    dynamics.velocity_derivatives,
    dynamics.draw_step_noise,
    observation.sensor_noise,
    observation.relative_bearing,
    observation.nearest_obstacle,
    observation.build_observation,
    rewards.step_reward,
]


def _host_calls(fn) -> list[str]:
    """Calls that read a tensor back to the host, outside ``_step``'s CPU-only branch."""
    tree = ast.parse(textwrap.dedent(inspect.getsource(fn)))
    # drop the `if self.device.type != "cpu": ... else: <CPU only>` branch
    for node in list(ast.walk(tree)):
        if isinstance(node, ast.If) and ast.unparse(node.test) == "self.device.type != 'cpu'":
            node.orelse = []
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Call):
            f = node.func
            name = f.id if isinstance(f, ast.Name) else getattr(f, "attr", None)
            if name in HOST_CALLS:
                found.append(f"{fn.__qualname__}: {ast.unparse(node)}")
    return found


def test_step_path_has_no_host_sync():
    """No ``.item()``/``bool()``/``int()``/``.tolist()``... on tensors in the step path (GPU)."""
    found = [c for fn in STEP_PATH for c in _host_calls(fn)]
    assert not found, found


def _fake_compile(calls: list, fail: bool = False):
    def compile(fn, **kwargs):
        calls.append(kwargs)

        def compiled(*args):
            if fail:
                raise RuntimeError("no C++ compiler (stand-in)")
            compiled.n += 1
            return fn(*args)

        compiled.n = 0
        return compiled

    return compile


def _roll(env: MiningEnv, steps: int, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    td = env.reset()
    obs = []
    for _ in range(steps):
        td.set("action", torch.rand(env.batch_size[0], 4, generator=g) * 2 - 1)
        out, td = env.step_and_maybe_reset(td)
        obs.append(out["next", "observation"])
    return torch.stack(obs)


def test_auto_compiles_after_compile_after_eager_steps(monkeypatch):
    calls: list = []
    monkeypatch.setattr(torch, "compile", _fake_compile(calls))
    cfg = EnvConfig(num_envs=3)
    env = MiningEnv(cfg, seed=1, compile_step="auto", compile_after=5)
    _roll(env, 5)
    assert calls == [] and env.compile_seconds is None
    _roll(env, 4)
    assert calls == [{"dynamic": False}]
    assert env._transition.n == 4 and env.compile_seconds is not None
    switched = _roll(MiningEnv(cfg, seed=1, compile_step="auto", compile_after=5), 9)
    assert torch.equal(switched, _roll(MiningEnv(cfg, seed=1), 9))  # same stream across the switch


def test_compile_step_true_compiles_at_construction(monkeypatch):
    calls: list = []
    monkeypatch.setattr(torch, "compile", _fake_compile(calls))
    env = MiningEnv(EnvConfig(num_envs=2), compile_step=True)
    assert len(calls) == 1
    _roll(env, 2)
    assert env._transition.n == 2 and env.compile_seconds is not None
    assert MiningEnv(EnvConfig(num_envs=2)).compile_step is False  # the class default: eager


def test_auto_falls_back_to_eager_when_compiling_fails(monkeypatch):
    cfg = EnvConfig(num_envs=3)
    eager = _roll(MiningEnv(cfg, seed=2), 6)
    monkeypatch.setattr(torch, "compile", _fake_compile([], fail=True))
    env = MiningEnv(cfg, seed=2, compile_step="auto", compile_after=2)
    with pytest.warns(RuntimeWarning, match="staying eager"):
        got = _roll(env, 6)
    assert torch.equal(got, eager)
    assert env.compile_step is False and env._transition is env_module.transition
    failing = MiningEnv(cfg, seed=2, compile_step=True)
    with pytest.raises(RuntimeError, match="stand-in"):
        _roll(failing, 1)


def test_bad_compile_step_is_refused():
    with pytest.raises(ValueError, match="compile_step"):
        MiningEnv(EnvConfig(num_envs=2), compile_step="yes")


def test_training_uses_auto_by_default():
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    from deepsea_rl.training import build

    conf = str(env_module.__file__).rsplit("/deepsea_rl/", 1)[0] + "/conf"
    with initialize_config_dir(config_dir=conf, version_base="1.3"):
        cfg = compose("config", overrides=["algo.num_envs=2"])
    comp = build(OmegaConf.to_container(cfg, resolve=True))
    assert comp.env.compile_step == "auto"


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_cuda_step_does_not_sync():
    env = MiningEnv(EnvConfig(num_envs=8), device="cuda")
    td = env.reset()
    td.set("action", torch.rand(8, 4, device="cuda") * 2 - 1)
    env._step(td)  # warm-up (lazy CUDA init may sync)
    torch.cuda.synchronize()
    torch.cuda.set_sync_debug_mode("error")
    try:
        env._step(td)
    finally:
        torch.cuda.set_sync_debug_mode("default")


@pytest.mark.slow
def test_real_compiled_step_tracks_eager():
    """The real ``torch.compile`` step (tracks-first physics) follows the eager env to ~1e-4
    over 12 steps with partial auto-resets (fused kernels round differently: not bit for bit)."""
    cfg = EnvConfig(num_envs=8, max_steps=5)
    compiled = MiningEnv(cfg, seed=3, compile_step=True)
    got = _roll(compiled, 12)
    assert compiled.compile_seconds is not None
    assert compiled._transition is not env_module.transition
    want = _roll(MiningEnv(cfg, seed=3), 12)
    torch.testing.assert_close(got, want, rtol=1e-4, atol=1e-4)

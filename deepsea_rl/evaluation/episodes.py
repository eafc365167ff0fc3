"""The one episode runner: every env of a batch plays one episode with a deterministic policy.

:func:`run_episodes` is the loop (reset, bind, act, check the action, step, stop when all are
done); :func:`rollout` records every step of a fixed layout batch for the protocols;
:func:`run_until_done` keeps per-episode aggregates (the classical tuner, tests, the learning
regression test).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import torch
from tensordict import TensorDict, TensorDictBase
from torch import nn
from torchrl.envs.utils import ExplorationType, set_exploration_type

from deepsea_rl.config import EnvConfig
from deepsea_rl.env import EVENTS, REWARD_TERMS, MiningEnv
from deepsea_rl.evaluation.settings import EvalSettings, EvaluationError
from deepsea_rl.scenarios import Layout
from deepsea_rl.td3_parts import MIN_FORWARD_ROWS, padded_rows

__all__ = ["StepHook", "run_episodes", "rollout", "chunked_rollout", "run_until_done"]

#: ``hook(t, action, next_td, alive)``: called after control step ``t`` with the applied
#: action ``[B, 4]``, the env's ``"next"`` TensorDict and the envs alive *before* the step.
StepHook = Callable[[int, torch.Tensor, TensorDictBase, torch.Tensor], None]


def _layout_td(layout: Layout) -> TensorDict:
    """Privileged view of the layout offered to policies under the ``"layout"`` key."""
    td = layout.to_tensordict()
    td.set("goal", layout.goal)
    return td


def _record_spec(n: int, t: int, device: torch.device) -> TensorDict:
    f32 = {"dtype": torch.float32, "device": device}
    b = {"dtype": torch.bool, "device": device}
    return TensorDict(
        {
            "valid": torch.zeros(n, t, **b),
            "action": torch.zeros(n, t, 4, **f32),
            "pose": torch.zeros(n, t, 3, **f32),
            "speed": torch.zeros(n, t, 1, **f32),
            "yaw_rate": torch.zeros(n, t, 1, **f32),
            "slip": torch.zeros(n, t, 4, **f32),
            "obstacle_distance": torch.zeros(n, t, 1, **f32),
            "target_distance": torch.zeros(n, t, 1, **f32),
            "waypoint_index": torch.zeros(n, t, 1, dtype=torch.int64, device=device),
            "reward": torch.zeros(n, t, 1, **f32),
            "done": torch.zeros(n, t, 1, **b),
            "reward_terms": TensorDict(
                {k: torch.zeros(n, t, 1, **f32) for k in REWARD_TERMS}, batch_size=[n, t]
            ),
            "events": TensorDict({k: torch.zeros(n, t, 1, **b) for k in EVENTS}, batch_size=[n, t]),
        },
        batch_size=[n, t],
        device=device,
    )


_RECORD_KEYS = (
    "pose",
    "speed",
    "yaw_rate",
    "slip",
    "obstacle_distance",
    "target_distance",
    "waypoint_index",
    "reward",
    "done",
)


class _Recorder:
    """Per-step records into a ``[n, T]`` TensorDict (:func:`_record_spec`).

    Writing one step straight into ``[:, t]`` touches one cache line (and page) per env and
    key; instead each step lands in a time-major staging buffer ``[chunk, n, ...]`` (one
    contiguous row per key) that is copied into ``[:, t0 : t0 + chunk]`` every ``chunk``
    steps (call :meth:`flush` after the last step). Plain copies: the values are unchanged.
    """

    def __init__(self, n: int, t_max: int, device: torch.device, chunk: int = 16) -> None:
        self.rec = _record_spec(n, t_max, device)
        self.chunk = max(1, min(int(chunk), t_max))
        stage = _record_spec(n, self.chunk, device)
        keys = [*((k,) for k in ("valid", "action", *_RECORD_KEYS))]
        keys += [("reward_terms", k) for k in REWARD_TERMS] + [("events", k) for k in EVENTS]
        #: (key, record leaf [n, T, ...], staging leaf [chunk, n, ...])
        self.leaves = [
            (key, self.rec.get(key), stage.get(key).transpose(0, 1).contiguous()) for key in keys
        ]
        self.start = 0  # first step held in the staging buffer
        self.count = 0  # steps held

    def record(
        self, t: int, action: torch.Tensor, nxt: TensorDictBase, alive: torch.Tensor
    ) -> None:
        """The :data:`StepHook` of :func:`rollout`: stage step ``t`` (steps come in order)."""
        if self.count == 0:
            self.start = t
        row = self.count
        for key, _, staged in self.leaves:
            if key == ("valid",):
                staged[row].copy_(alive)
            elif key == ("action",):
                staged[row].copy_(action)
            else:
                staged[row].copy_(nxt.get(key))
        self.count += 1
        if self.count == self.chunk:
            self.flush()

    def flush(self) -> None:
        """Copy the staged steps into the record."""
        m, t0 = self.count, self.start
        if m:
            for _, leaf, staged in self.leaves:
                leaf[:, t0 : t0 + m].copy_(staged[:m].transpose(0, 1))
        self.count = 0


def _policy_error(policy: nn.Module, problem: str) -> EvaluationError:
    name = getattr(policy, "policy_info", {}).get("name", type(policy).__name__)
    return EvaluationError(f"policy {name!r} {problem}")


def _act(policy: nn.Module, td: TensorDictBase, alive: torch.Tensor) -> TensorDictBase:
    """``policy(td)``; for a policy marked ``rowwise`` (each row's action depends on that row's
    observation only: the checkpoint actors of :mod:`deepsea_rl.policies`) on a CPU batch, the
    policy runs on the live rows only (at least :data:`~deepsea_rl.td3_parts.MIN_FORWARD_ROWS`,
    see :func:`~deepsea_rl.td3_parts.rows_forward`: the same numbers as on the whole batch) and
    the finished rows, which the env no longer steps, get a zero action."""
    n = alive.shape[0]
    if not getattr(policy, "rowwise", False) or alive.device.type != "cpu" or n < MIN_FORWARD_ROWS:
        return policy(td)
    if bool(alive.all()):
        return policy(td)
    keep = padded_rows(alive)
    sub = policy(td.select(*policy.in_keys)[keep])
    part = sub.get("action")
    action = torch.zeros((n, *part.shape[1:]), dtype=part.dtype, device=part.device)
    action[keep] = part
    td.set("action", action)
    return td


def _checked_action(
    policy: nn.Module, td: TensorDictBase, alive: torch.Tensor, t: int
) -> tuple[TensorDictBase, torch.Tensor]:
    """The policy's action for step ``t``, checked (shape, finite) and clipped to [-1, 1]."""
    n = alive.shape[0]
    try:
        out = _act(policy, td, alive)
    except Exception as exc:  # e.g. an export traced for one fixed batch size
        detail = str(exc).strip().splitlines()[0][:200] if str(exc).strip() else ""
        raise _policy_error(
            policy, f"failed at step {t} on a batch of {n} ({type(exc).__name__}: {detail})"
        ) from exc
    td = out if isinstance(out, TensorDictBase) else td
    if "action" not in td.keys():
        raise _policy_error(policy, "wrote no 'action' key")
    action = td.get("action")
    if tuple(action.shape) != (n, 4):
        raise _policy_error(
            policy, f"wrote an action of shape {tuple(action.shape)}, expected ({n}, 4)"
        )
    if not bool((torch.isfinite(action).all(dim=-1) | ~alive).all()):  # no boolean gather
        raise _policy_error(policy, f"produced a non-finite action at step {t}")
    action = torch.nan_to_num(action.float(), 0.0).clamp(-1.0, 1.0)
    td.set("action", action)
    return td, action


def run_episodes(
    env: MiningEnv,
    policy: nn.Module,
    hook: StepHook,
    max_steps: int,
    progress: Callable[[int, int], None] | None = None,
) -> int:
    """Play one episode per env from ``env.reset()`` until every env is done (or ``max_steps``).

    The policy acts deterministically without grad; ``policy.bind_env(env)`` /
    ``policy.bind(env)`` is called once after the reset when present, and the policy sees the
    layout (privileged) under ``"layout"``. After an env's first ``done`` its row is frozen
    (``MiningEnv.set_active_rows``: the live rows' results stay bit-identical) and ``alive``
    tells the hook. Returns the number of steps played.
    """
    n = int(env.batch_size[0])
    alive = torch.ones(n, dtype=torch.bool, device=env.device)
    bind = getattr(policy, "bind_env", None) or getattr(policy, "bind", None)
    used = 0
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        td = env.reset()
        layout_td = _layout_td(env.layout.clone())
        if callable(bind):
            bind(env)
        for t in range(max_steps):
            td.set("layout", layout_td)
            td, action = _checked_action(policy, td, alive, t)
            td.exclude("layout", inplace=True)
            nxt = env.step(td).get("next")
            hook(t, action, nxt, alive)
            alive = alive & ~nxt.get("done").reshape(n)
            env.set_active_rows(alive)  # finished rows stop stepping (bit-identical)
            used = t + 1
            td = nxt
            n_alive = int(alive.sum())
            if progress is not None:
                progress(used, n_alive)
            if n_alive == 0:
                break
    return used


def rollout(
    policy: nn.Module,
    layout: Layout,
    env_config: EnvConfig | None = None,
    *,
    seed: int = 0,
    device: str | torch.device = "cpu",
    progress: Callable[[int, int], None] | None = None,
    compile_step: bool = False,
) -> TensorDict:
    """Run every layout row once, as one env batch, until all episodes are done.

    Args:
        policy: TensorDict module writing ``"action"``; called on the env's tensordict plus a
            ``"layout"`` sub-tensordict (privileged; see :mod:`deepsea_rl.policies`).
        layout: ``[B]`` layouts; env ``i`` plays row ``i``.
        env_config: env settings (SPEC defaults when ``None``); ``num_envs`` is set to ``B``.
        seed: env noise seed.
        progress: ``progress(step, n_alive)`` after each control step.
        compile_step: ``MiningEnv(compile_step=...)``; ``True`` compiles the env step (for this
            batch size; not bit-identical to eager, see ``EvalSettings.env_compile``).

    Returns:
        TensorDict ``[B, T]`` (``T`` = steps until the last episode ended) with ``valid`` (the
        step belongs to the trial: up to and including its terminal step), ``action`` (as
        applied, clipped to [-1, 1]), the true ``pose``/``speed``/``yaw_rate``/``slip`` after the
        step, ``obstacle_distance``, ``target_distance``, ``waypoint_index``, ``reward``,
        ``done``, ``reward_terms`` and ``events``. Masked steps hold whatever the env produced.
    """
    cfg = env_config if env_config is not None else EnvConfig()
    n = int(layout.batch_size[0])
    cfg = dataclasses.replace(cfg, num_envs=n)
    env = MiningEnv(cfg, seed=seed, device=device, fixed_layout=layout, compile_step=compile_step)
    t_max = int(layout.max_steps.max())
    recorder = _Recorder(n, t_max, env.device)
    used = run_episodes(env, policy, recorder.record, t_max, progress)
    recorder.flush()
    rec = recorder.rec
    return rec[:, :used].clone() if used < t_max else rec


def chunked_rollout(
    policy: nn.Module,
    layout: Layout,
    settings: EvalSettings,
    seed: int,
    progress: Callable[[int, int], None] | None,
) -> TensorDict:
    """:func:`rollout` in chunks of at most ``settings.max_batch`` envs, padded to one ``T``."""
    n = int(layout.batch_size[0])
    if n <= settings.max_batch:
        return rollout(
            policy,
            layout,
            settings.env,
            seed=seed,
            device=settings.device,
            progress=progress,
            compile_step=settings.env_compile,
        )
    parts = []
    for i, lo in enumerate(range(0, n, settings.max_batch)):
        chunk = layout[lo : lo + settings.max_batch]
        parts.append(
            rollout(
                policy,
                chunk,
                settings.env,
                seed=seed + 7919 * (i + 1),
                device=settings.device,
                progress=progress,
                compile_step=settings.env_compile,
            )
        )
    t = max(p.batch_size[1] for p in parts)

    def pad(td: TensorDict) -> TensorDict:
        extra = t - td.batch_size[1]
        if extra == 0:
            return td
        tail = td[:, -1:].expand(td.batch_size[0], extra).clone()
        tail["valid"] = torch.zeros_like(tail["valid"])
        return torch.cat([td, tail], dim=1)

    return torch.cat([pad(p) for p in parts], dim=0)


def run_until_done(
    env: MiningEnv, policy: nn.Module, max_steps: int | None = None
) -> dict[str, torch.Tensor]:
    """One episode per env (from ``env.reset()``) with per-episode aggregates.

    Runs :func:`run_episodes` (so ``policy.bind(env)`` is called after the reset). Returns
    per-env tensors ``[num_envs]``: ``goal``, ``collision``, ``timeout`` (bool), ``steps``
    (int), ``return`` (sum of rewards), ``mean_abs_y`` (m, mean |y| of the true position),
    ``mean_speed`` (m/s), ``min_clearance`` (m, true obstacle surface distance minus R_eff, min
    over the episode), and ``xy`` ``[num_envs, T, 2]`` the true trajectory (NaN after the end).
    """
    n, dev = int(env.batch_size[0]), env.device
    acc = {k: torch.zeros(n, dtype=torch.bool, device=dev) for k in EVENTS}
    sums = {k: torch.zeros(n, device=dev) for k in ("return", "abs_y", "speed")}
    steps = torch.zeros(n, dtype=torch.long, device=dev)
    min_clear = torch.full((n,), math.inf, device=dev)
    reach = env.config.robot.effective_radius
    xy: list[torch.Tensor] = []

    def accumulate(t: int, action: torch.Tensor, nxt: TensorDictBase, alive: torch.Tensor) -> None:
        nonlocal min_clear
        pose = nxt.get("pose")
        steps.add_(alive.long())
        sums["return"] += torch.where(alive, nxt.get("reward").squeeze(-1), 0.0)
        sums["abs_y"] += torch.where(alive, pose[:, 1].abs(), 0.0)
        sums["speed"] += torch.where(alive, nxt.get("speed").squeeze(-1), 0.0)
        clear = nxt.get("obstacle_distance").squeeze(-1) - reach
        min_clear = torch.where(alive, torch.minimum(min_clear, clear), min_clear)
        xy.append(torch.where(alive.unsqueeze(-1), pose[:, :2], math.nan))
        for k in EVENTS:
            acc[k] |= alive & nxt.get(("events", k)).squeeze(-1)

    limit = max_steps or int(env.layout.max_steps.max()) + 1
    run_episodes(env, policy, accumulate, limit)
    cnt = steps.clamp(min=1).float()
    return {
        **acc,
        "steps": steps,
        "return": sums["return"],
        "mean_abs_y": sums["abs_y"] / cnt,
        "mean_speed": sums["speed"] / cnt,
        "min_clearance": min_clear,
        "xy": torch.stack(xy, dim=1),
    }

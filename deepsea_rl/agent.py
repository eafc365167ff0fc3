"""TD3 agent pieces (SPEC §5, Table 4), in the spirit of TorchRL's ``sota-implementations/td3``.

- :func:`make_actor`: deterministic policy ``observation -> action`` (MLP, tanh-bounded);
- :func:`make_qvalue` / :func:`make_critics`: ``(observation, action) -> state_action_value``;
- :func:`make_exploration_policy`: actor + Gaussian noise with ``σ2 · 0.9^(t/5000)``;
- :func:`make_td3_loss`: :class:`~torchrl.objectives.TD3Loss` (twin critics, target policy
  smoothing) reading ``("next", keys.TERMINAL)`` as its terminal flag, with a TD(0) estimator that
  discounts each sample by ``γ^steps_to_next_obs`` (the n-step count written by
  :mod:`deepsea_rl.replay`);
- :func:`make_target_updater`, :func:`make_optimizers`, :func:`update_step` (one TD3 update,
  Fujimoto's delay rule :func:`actor_update_due`) and :func:`make_update_fn` (the same update
  as a possibly compiled callable, used by :mod:`deepsea_rl.training`).

The layers :class:`~deepsea_rl.td3_parts.ScaledTanh` / :class:`~deepsea_rl.td3_parts.TieSides`
and :class:`~deepsea_rl.td3_parts.FirstCriticTD3Loss` live in :mod:`deepsea_rl.td3_parts`
(shared with :mod:`deepsea_rl.fast_td3` without an import cycle) and are re-exported here.

After :func:`make_td3_loss` the loss owns the parameters: the actor module shares its
parameters with ``loss.actor_network_params`` (so the collector's policy sees every update),
while the critics' parameters are stacked into ``loss.qvalue_network_params``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictSequential
from torch import nn
from torchrl.data import Bounded
from torchrl.envs.utils import ExplorationType, exploration_type
from torchrl.modules import MLP, AdditiveGaussianModule, ValueOperator
from torchrl.objectives import SoftUpdate, TD3Loss, ValueEstimators

from deepsea_rl.fast_td3 import FastTD3Update
from deepsea_rl.keys import DONE, STEPS_TO_NEXT_OBS, TERMINAL
from deepsea_rl.td3_parts import (
    BALANCE_BEARING,
    FirstCriticTD3Loss,
    MirrorIn,
    MirrorOut,
    ObstacleFreeMirror,
    ScaledTanh,
    ThrottleOffObstacles,
    TieSides,
    check_bearing_band,
    check_throttle_mode,
    no_obstacle_detected,
)
from deepsea_rl.train_config import (
    MIRROR_MODES,
    check_env_scale_scope,
    check_env_scales,
    is_mirror_mode,
)

#: Old name of :class:`~deepsea_rl.td3_parts.ScaledTanh` (full-pickle actors refer to it).
_ScaledTanh = ScaledTanh

__all__ = [
    "MIRROR_MODES",
    "UPDATE_IMPLS",
    "ExponentialGaussianModule",
    "FirstCriticTD3Loss",
    "MirrorIn",
    "MirrorOut",
    "ObstacleFreeMirror",
    "ScaledTanh",
    "TieSides",
    "actor_update_due",
    "exploration_sigma",
    "make_action_spec",
    "make_actor",
    "make_critics",
    "make_exploration_policy",
    "make_optimizers",
    "make_qvalue",
    "make_target_updater",
    "make_td3_loss",
    "make_update_fn",
    "mirror_actor",
    "throttle_actor",
    "unmirror_actor",
    "unthrottle_actor",
    "target_actor_state",
    "update_step",
]

#: ``make_update_fn(impl=...)`` / ``algo.update_impl`` choices.
UPDATE_IMPLS = ("torchrl", "fast")
OBS_DIM = 12
ACTION_DIM = 4
HIDDEN = (256, 256)


def make_action_spec(
    action_dim: int = ACTION_DIM, action_low: float = -1.0, action_high: float = 1.0
) -> Bounded:
    """Box action spec ``[action_low, action_high]^action_dim`` (float32)."""
    return Bounded(low=action_low, high=action_high, shape=(action_dim,), dtype=torch.float32)


def make_actor(
    obs_dim: int = OBS_DIM,
    action_dim: int = ACTION_DIM,
    hidden: Sequence[int] = HIDDEN,
    action_low: float = -1.0,
    action_high: float = 1.0,
    tie_sides: bool = False,
    mirror: bool | str = False,
) -> TensorDictModule:
    """Deterministic actor: ReLU MLP, tanh output scaled to the action bounds.

    ``tie_sides=True``: the MLP has 2 outputs (left, right) and both tracks of a side get the
    same command (:class:`TieSides`); the action stays 4-wide, so env, critics and TD3 are
    unchanged. In the SPEC §1.3 model the front and rear track of a side are interchangeable
    (equal load and contact; the yaw moment sees only side sums), while an untied actor can
    settle on a "diagonal" command (L1 and R2 fast, L2 and R1 slow) whose speed is capped by
    the slower track of each side: see docs/experiments.md.

    ``mirror=True``: the left-right equivariant actor ``π(s) = (f(s) + M_a f(M_s s)) / 2``
    (:class:`MirrorIn` / :class:`MirrorOut`; ``M_s`` mirrors the observation, ``M_a`` swaps the
    sides), so ``π(M_s s) = M_a π(s)`` exactly: an actor cannot learn a steering bias to one
    side. Costs one more actor forward on a doubled batch. ``mirror="obstacle_free"``: the same
    only while no obstacle is detected (:class:`ObstacleFreeMirror`); with one in range the
    actor is free to pick a side to pass it.
    """
    if tie_sides and action_dim != 4:
        raise ValueError(f"tie_sides needs the 4-track action (L1 L2 R1 R2), got {action_dim}")
    if not is_mirror_mode(mirror):
        raise ValueError(f"mirror must be false, true or 'obstacle_free', got {mirror!r}")
    if mirror and (action_dim != ACTION_DIM or obs_dim < OBS_DIM or (obs_dim - OBS_DIM) % 2):
        raise ValueError(
            "mirror needs the SPEC observation (12, or 12 + 2 (k - 1) with k obstacles observed) "
            f"and action (4), got {obs_dim}, {action_dim}"
        )
    layers: list[nn.Module] = [MirrorIn()] if mirror is True else []
    layers += [
        MLP(
            in_features=obs_dim,
            out_features=2 if tie_sides else action_dim,
            num_cells=list(hidden),
            activation_class=nn.ReLU,
        ),
        ScaledTanh(action_low, action_high),
    ]
    if tie_sides:
        layers.append(TieSides())
    if mirror is True:
        layers.append(MirrorOut())
    net: nn.Module = nn.Sequential(*layers)
    if mirror == "obstacle_free":
        net = nn.Sequential(ObstacleFreeMirror(net))
    return TensorDictModule(net, in_keys=["observation"], out_keys=["action"])


def _check_mirror_mode(mode: bool | str) -> bool | str:
    """``mode`` if it is a mirror mode (false, true, ``"obstacle_free"``); else ValueError."""
    if not is_mirror_mode(mode):
        raise ValueError(f"mirror mode must be false, true or 'obstacle_free', got {mode!r}")
    return mode


def mirror_actor(actor: TensorDictModule, mode: bool | str) -> TensorDictModule:
    """The unmirrored actor ``actor`` (of :func:`make_actor`) deployed with the mirror ``mode``.

    The result shares ``actor``'s modules (no copy: it follows its weights) and is laid out as
    ``make_actor(..., mirror=mode)``, so its ``state_dict`` loads there: ``True`` gives
    ``π(s) = (f(s) + M_a f(M_s s)) / 2`` everywhere, ``"obstacle_free"`` only while no obstacle is
    detected, ``False`` returns ``actor`` itself. Used for ``train.deploy_mirror``: the trained
    actor ``f`` stays free, the deployed one cannot steer with a bias to one side on a path.
    """
    if not _check_mirror_mode(mode):
        return actor
    net = actor.module
    if not isinstance(net, nn.Sequential) or any(
        isinstance(m, (MirrorIn, MirrorOut, ObstacleFreeMirror)) for m in net
    ):
        raise ValueError("mirror_actor needs an unmirrored actor of make_actor(mirror=False)")
    if mode == "obstacle_free":
        wrapped: nn.Module = nn.Sequential(ObstacleFreeMirror(net))
    else:
        wrapped = nn.Sequential(MirrorIn(), *net, MirrorOut())
    return TensorDictModule(wrapped, in_keys=list(actor.in_keys), out_keys=list(actor.out_keys))


def unmirror_actor(actor: TensorDictModule, mode: bool | str) -> TensorDictModule:
    """The inverse of :func:`mirror_actor`: the unmirrored actor ``f`` inside ``actor``.

    Meaningful only where the mirror was added at deployment (``train.deploy_mirror``); an actor
    trained with ``algo.actor_mirror`` learned ``f`` only as part of the mirrored policy.
    """
    if not _check_mirror_mode(mode):
        return actor
    net = actor.module
    if mode == "obstacle_free":
        if not (len(net) == 1 and isinstance(net[0], ObstacleFreeMirror)):
            raise ValueError("unmirror_actor: the actor has no obstacle-free mirror")
        inner = net[0].net
    else:
        if not (isinstance(net[0], MirrorIn) and isinstance(net[-1], MirrorOut)):
            raise ValueError("unmirror_actor: the actor has no mirror")
        inner = nn.Sequential(*list(net)[1:-1])
    return TensorDictModule(inner, in_keys=list(actor.in_keys), out_keys=list(actor.out_keys))


def throttle_actor(
    actor: TensorDictModule,
    mode: bool | str = True,
    bearing: tuple[float, float] | list[float] = BALANCE_BEARING,
) -> TensorDictModule:
    """``actor`` driven at full throttle while no obstacle is detected (``train.deploy_throttle``).

    The result shares ``actor``'s modules and wraps them in :class:`ThrottleOffObstacles`;
    ``mode=False`` returns ``actor`` itself, ``"balanced"`` side-balances first with the bearing
    band ``bearing`` (``(lo, hi)``, rad; :func:`~deepsea_rl.td3_parts.balance_sides`). Its
    ``state_dict`` has other keys than ``actor``'s: checkpoints hold the unthrottled actor and
    ``actor_spec.throttle`` (:func:`unthrottle_actor`).
    """
    if not check_throttle_mode(mode):
        return actor
    if isinstance(actor.module, ThrottleOffObstacles):
        raise ValueError("throttle_actor: the actor is already throttled")
    balance = check_bearing_band(bearing) if mode == "balanced" else None
    return TensorDictModule(
        ThrottleOffObstacles(actor.module, balance=balance),
        in_keys=list(actor.in_keys),
        out_keys=list(actor.out_keys),
    )


def unthrottle_actor(actor: TensorDictModule) -> TensorDictModule:
    """The actor inside :func:`throttle_actor`'s result; ``actor`` itself if it is not throttled."""
    if not isinstance(actor.module, ThrottleOffObstacles):
        return actor
    return TensorDictModule(
        actor.module.net, in_keys=list(actor.in_keys), out_keys=list(actor.out_keys)
    )


def make_qvalue(
    obs_dim: int = OBS_DIM,
    action_dim: int = ACTION_DIM,
    hidden: Sequence[int] = HIDDEN,
    layer_norm: bool = False,
) -> ValueOperator:
    """Critic ``Q(s, a)``: ReLU MLP on ``cat(observation, action)`` -> ``state_action_value``.

    ``layer_norm=True`` puts a ``LayerNorm`` after every hidden linear layer (before the ReLU),
    the normalised critic of e.g. Ball et al. 2023 / SimBa.
    """
    norm = {}
    if layer_norm:
        norm = {
            "norm_class": nn.LayerNorm,
            "norm_kwargs": [{"normalized_shape": int(h)} for h in hidden],
        }
    net = MLP(
        in_features=obs_dim + action_dim,
        out_features=1,
        num_cells=list(hidden),
        activation_class=nn.ReLU,
        **norm,
    )
    return ValueOperator(net, in_keys=["observation", "action"], out_keys=["state_action_value"])


def make_critics(
    obs_dim: int = OBS_DIM,
    action_dim: int = ACTION_DIM,
    hidden: Sequence[int] = HIDDEN,
    num_critics: int = 2,
    layer_norm: bool = False,
) -> list[ValueOperator]:
    """``num_critics`` independently initialised critics (TD3's twin Q networks)."""
    return [make_qvalue(obs_dim, action_dim, hidden, layer_norm) for _ in range(num_critics)]


def exploration_sigma(
    t: int | float,
    sigma0: float = 0.1,
    base: float = 0.9,
    every: float = 5000,
    sigma_min: float = 0.0,
) -> float:
    """Exploration noise std after ``t`` env steps: ``max(sigma_min, sigma0 · base^(t / every))``.

    Table 4 is ``sigma_min = 0`` (the noise is below 0.01 after ~110 k frames).
    """
    return max(sigma_min, sigma0 * base ** (t / every))


class ExponentialGaussianModule(AdditiveGaussianModule):
    """Additive Gaussian exploration noise with ``σ(t) = max(σ_min, σ0 · base^(t / every))``.

    ``t`` counts environment steps (frames) and advances with :meth:`step`; it is a buffer,
    so it is saved with ``state_dict``. Noise is only added under the RANDOM exploration
    type (the collector's default) and actions are projected back into the spec's box.

    ``env_scales=(lo, hi)`` with ``num_envs=N`` gives each of the ``N`` batched envs its own
    noise level, ``σ_i(t) = σ(t) · (lo + (hi − lo) · i / (N − 1))`` for env ``i`` (fixed for the
    run; episodes are drawn alike in every env, so this equals FastTD3's per-env levels redrawn
    at each reset in distribution, without a reset hook). Actions must then come in batches of
    ``[N, action_dim]``, as the collector sends them. ``env_scale_scope="obstacle_free"`` applies
    the levels only to rows whose observation detects no obstacle (SPEC §2.2); rows that see one
    explore with the plain ``σ(t)``. The module then also reads ``"observation"``.
    """

    def __init__(
        self,
        spec: Bounded,
        sigma_init: float = 0.1,
        decay_base: float = 0.9,
        decay_every: float = 5000,
        sigma_min: float = 0.0,
        *,
        action_key: str = "action",
        env_scales: Sequence[float] | None = None,
        num_envs: int = 0,
        env_scale_scope: str = "all",
    ) -> None:
        bad = sigma_init < 0 or not 0.0 < decay_base <= 1.0 or decay_every <= 0
        if bad or not 0.0 <= sigma_min < float("inf"):
            raise ValueError(
                f"bad exploration schedule: sigma_init={sigma_init}, decay_base={decay_base}, "
                f"decay_every={decay_every}, sigma_min={sigma_min}"
            )
        super().__init__(spec, sigma_init=float(sigma_init), sigma_end=0.0, action_key=action_key)
        self.decay_base = float(decay_base)
        self.decay_every = float(decay_every)
        self.sigma_min = float(sigma_min)
        self.register_buffer("env_steps", torch.zeros((), dtype=torch.int64))
        scale = None  # a None buffer stays out of state_dict: older checkpoints still load
        if env_scales is not None:
            lo, hi = check_env_scales(env_scales, num_envs)
            scale = torch.linspace(lo, hi, num_envs).unsqueeze(-1)
        self.register_buffer("env_scale", scale)
        self.env_scale_scope = check_env_scale_scope(env_scale_scope)
        self._scoped = env_scales is not None and env_scale_scope == "obstacle_free"
        if self._scoped:
            self.in_keys = [self.action_key, "observation"]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Add the noise (RANDOM exploration only); the scoped levels read the observation."""
        if not self._scoped:
            return super().forward(tensordict)
        if exploration_type() in (ExplorationType.RANDOM, None):
            free = no_obstacle_detected(tensordict.get("observation"))
            action = self._level_noise(tensordict.get(self.action_key), free)
            tensordict.set(self.action_key, action)
        return tensordict

    def step(self, frames: int = 1) -> None:
        """Advance the schedule by ``frames`` environment steps (no host sync)."""
        self.env_steps.add_(frames)
        self._refresh_sigma()

    def set_env_steps(self, t: int) -> None:
        """Jump the schedule to ``t`` environment steps (e.g. when resuming)."""
        self.env_steps.fill_(t)
        self._refresh_sigma()

    def _refresh_sigma(self) -> None:
        exponent = self.env_steps.to(torch.float64) / self.decay_every
        sigma = self.sigma_init.to(torch.float64) * torch.pow(self.decay_base, exponent)
        self.sigma.copy_(sigma.clamp_min(self.sigma_min))

    def _add_noise(self, action: torch.Tensor) -> torch.Tensor:
        if self.env_scale is None:
            return super()._add_noise(action)
        return self._level_noise(action, None)

    def _level_noise(self, action: torch.Tensor, free_rows: torch.Tensor | None) -> torch.Tensor:
        """``action`` plus noise at each env's level (level 1 where ``free_rows`` is False)."""
        n = self.env_scale.shape[0]
        if action.ndim != 2 or action.shape[0] != n:
            raise ValueError(
                f"per-env exploration noise (algo.exploration_env_scales) is set up for {n} "
                f"envs and needs actions of shape [{n}, action_dim], got {tuple(action.shape)}"
            )
        noise = torch.normal(mean=self.mean.expand(action.shape), std=self.std.expand(action.shape))
        scale = self.env_scale
        if free_rows is not None:
            scale = torch.where(free_rows, scale, torch.ones_like(scale))
        action = action + noise.to(action.device) * (self.sigma * scale)
        return self.spec[self.action_key].project(action)


def make_exploration_policy(
    actor: TensorDictModule,
    sigma_init: float = 0.1,
    decay_base: float = 0.9,
    decay_every: float = 5000,
    action_dim: int = ACTION_DIM,
    action_low: float = -1.0,
    action_high: float = 1.0,
    sigma_min: float = 0.0,
    env_scales: Sequence[float] | None = None,
    num_envs: int = 0,
    env_scale_scope: str = "all",
) -> TensorDictSequential:
    """``actor`` followed by :class:`ExponentialGaussianModule` (index 1 of the result).

    The noise module is ``policy[1]`` (``training.Components.exploration`` keeps it by name);
    call its ``step(frames)`` once per collector batch with the batch's number of env frames.
    ``env_scales`` / ``num_envs`` / ``env_scale_scope``: per-env noise levels (see the module).
    """
    spec = make_action_spec(action_dim, action_low, action_high)
    noise = ExponentialGaussianModule(
        spec, sigma_init, decay_base, decay_every, sigma_min,
        env_scales=env_scales, num_envs=num_envs, env_scale_scope=env_scale_scope,
    )  # fmt: skip
    return TensorDictSequential(actor, noise)


def make_td3_loss(
    actor: TensorDictModule,
    qvalue: TensorDictModule | Sequence[TensorDictModule],
    gamma: float,
    policy_noise: float = 0.2,
    noise_clip: float = 0.5,
    action_low: float = -1.0,
    action_high: float = 1.0,
    loss_function: str = "l2",
    terminal_key: str = TERMINAL,
    deactivate_vmap: bool = False,
) -> TD3Loss:
    """TD3 loss with twin critics reading ``("next", terminal_key)`` for the bootstrap mask.

    ``qvalue`` is either two critics (see :func:`make_critics`, their params get stacked) or a
    single critic (TorchRL then resamples the second copy). The TD(0) target is
    ``r + γ^k · (1 − terminal) · min_i Q'_i(s', clip(π'(s') + clip(ε, ±c), low, high))`` with
    ``k = batch["steps_to_next_obs"]`` (1 when absent); the actor loss is ``-Q_1(s, π(s))``
    (:class:`FirstCriticTD3Loss`). ``deactivate_vmap=True`` runs the twin
    critics in a Python loop instead of ``torch.vmap`` (same maths).
    """
    if not 0.0 < gamma <= 1.0:
        raise ValueError(f"gamma must be in (0, 1], got {gamma}")
    loss = FirstCriticTD3Loss(
        actor_network=actor,
        qvalue_network=list(qvalue) if isinstance(qvalue, Sequence) else qvalue,
        bounds=(action_low, action_high),
        num_qvalue_nets=2,
        policy_noise=policy_noise,
        noise_clip=noise_clip,
        loss_function=loss_function,
        delay_actor=True,
        delay_qvalue=True,
        deactivate_vmap=deactivate_vmap,
    )
    loss.set_keys(
        action="action",
        state_action_value="state_action_value",
        reward="reward",
        done=DONE,
        terminated=terminal_key,
    )
    loss.make_value_estimator(ValueEstimators.TD0, gamma=gamma)
    # TD0Estimator raises gamma to this per-sample power (the n-step count k).
    loss.value_estimator.set_keys(steps_to_next_obs=STEPS_TO_NEXT_OBS)
    return loss


def target_actor_state(loss: TD3Loss) -> dict[str, torch.Tensor]:
    """The TD3 target actor's weights as a ``state_dict`` of the actor (detached views).

    The target actor is the Polyak average of the actor (rate ``tau`` per actor update), so it
    changes more slowly than the actor itself: ``train.deploy_actor=target`` validates and saves
    it.
    """
    params = loss.target_actor_network_params.flatten_keys(".")
    return {k: v.detach() for k, v in params.items()}


def make_target_updater(loss: TD3Loss, tau: float = 0.0005) -> SoftUpdate:
    """Polyak updater ``θ' ← (1 − τ)·θ' + τ·θ`` for the target actor and critics."""
    return SoftUpdate(loss, tau=tau)


def make_optimizers(
    loss: TD3Loss, actor_lr: float = 1e-4, critic_lr: float = 1e-4, fused: bool = False
) -> tuple[torch.optim.Adam, torch.optim.Adam]:
    """``(actor_optimizer, critic_optimizer)``: Adam over the loss's actor / critic params.

    ``fused=True`` uses PyTorch's single-kernel Adam (CPU and CUDA; same maths, a little faster).
    """
    actor_params = [p for p in loss.actor_network_params.values(True, True) if p.requires_grad]
    critic_params = [p for p in loss.qvalue_network_params.values(True, True) if p.requires_grad]
    kwargs = {"fused": True} if fused else {}
    return (
        torch.optim.Adam(actor_params, lr=actor_lr, **kwargs),
        torch.optim.Adam(critic_params, lr=critic_lr, **kwargs),
    )


def actor_update_due(update_index: int, policy_delay: int) -> bool:
    """Fujimoto's delay rule: whether TD3 update number ``update_index`` (0-based) also moves
    the actor and the targets, i.e. on updates ``policy_delay - 1, 2·policy_delay - 1, …``."""
    return (update_index + 1) % policy_delay == 0


def update_step(
    loss: TD3Loss,
    batch: TensorDictBase,
    actor_optimizer: torch.optim.Optimizer,
    critic_optimizer: torch.optim.Optimizer,
    target_updater: SoftUpdate,
    update_index: int,
    policy_delay: int = 2,
) -> dict[str, torch.Tensor]:
    """One TD3 update: a critic step; every ``policy_delay``-th call an actor + target step.

    ``update_index`` is the number of earlier calls (0-based), so the actor moves on calls
    ``policy_delay - 1, 2·policy_delay - 1, …`` as in Fujimoto et al. Returns detached tensors
    (no host sync): ``"loss_qvalue"``, ``"q_value"`` (mean predicted Q of both critics),
    ``"target_value"`` (mean TD target) and, only when the actor was updated, ``"loss_actor"``.
    """
    update_actor = actor_update_due(update_index, policy_delay)
    loss_qvalue, loss_actor, q_value, target_value = _td3_update(
        loss, batch, actor_optimizer, critic_optimizer, target_updater, update_actor
    )
    out = {"loss_qvalue": loss_qvalue, "q_value": q_value, "target_value": target_value}
    if update_actor:
        out["loss_actor"] = loss_actor
    return out


def _td3_update(
    loss: TD3Loss,
    batch: TensorDictBase,
    actor_optimizer: torch.optim.Optimizer,
    critic_optimizer: torch.optim.Optimizer,
    target_updater: SoftUpdate,
    update_actor: bool,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Critic step, then (if ``update_actor``) actor step + Polyak target update.

    Returns detached ``(loss_qvalue, loss_actor, q_value, target_value)``; ``loss_actor`` is 0
    when the actor was not updated. A prioritized batch (with ``priority_weight``, which
    ``TD3Loss`` reads) gets its rows' new priorities ``td_error = max_i |Q_i − y|`` written to it.
    """
    loss_qvalue, meta = loss.value_loss(batch)
    if "priority_weight" in batch.keys():
        batch.set("td_error", meta["td_error"].detach().max(0)[0].sqrt())
    critic_optimizer.zero_grad(set_to_none=True)
    loss_qvalue.backward()
    critic_optimizer.step()
    if update_actor:
        loss_actor, _ = loss.actor_loss(batch)
        actor_optimizer.zero_grad(set_to_none=True)
        loss_actor.backward()
        actor_optimizer.step()
        target_updater.step()
        loss_actor = loss_actor.detach()
    else:
        loss_actor = torch.zeros_like(loss_qvalue.detach())
    return (
        loss_qvalue.detach(),
        loss_actor,
        meta["pred_value"].mean(),
        meta["target_value"].mean(),
    )


def make_update_fn(
    loss: TD3Loss,
    actor_optimizer: torch.optim.Optimizer,
    critic_optimizer: torch.optim.Optimizer,
    target_updater: SoftUpdate,
    compile: bool | dict = False,
    impl: str = "torchrl",
) -> Callable[[TensorDictBase, bool], tuple[torch.Tensor, ...]]:
    """``update(batch, update_actor) -> (loss_qvalue, loss_actor, q_value, target_value)``.

    The TD3 update of :func:`update_step` (the caller applies the ``policy_delay`` rule) as one
    callable; ``compile=True`` (or a dict of ``torch.compile`` kwargs) wraps it in
    :func:`torch.compile`. The outputs are detached tensors, so a caller can accumulate them
    without host syncs.

    ``impl="torchrl"`` runs ``loss.value_loss`` / ``loss.actor_loss`` and ``target_updater``;
    ``impl="fast"`` runs :class:`deepsea_rl.fast_td3.FastTD3Update`, the same maths on the same
    tensors without TensorDict bookkeeping (bit-identical results, ``tests/test_fast_update.py``;
    1.3-1.8x faster on CPU). The fast one also exposes ``update.step(obs, act, reward, next_obs,
    terminal, steps, update_actor)`` for callers that hold the tensors.
    """
    if impl not in UPDATE_IMPLS:
        raise ValueError(f"update impl must be 'torchrl' or 'fast', got {impl!r}")
    if impl == "fast":
        fast = FastTD3Update(loss, actor_optimizer, critic_optimizer, target_updater)
        if compile:
            kwargs = compile if isinstance(compile, dict) else {}
            return torch.compile(fast.__call__, **kwargs)
        return fast

    def update(batch: TensorDictBase, update_actor: bool) -> tuple[torch.Tensor, ...]:
        return _td3_update(
            loss, batch, actor_optimizer, critic_optimizer, target_updater, update_actor
        )

    if compile:
        kwargs = compile if isinstance(compile, dict) else {}
        return torch.compile(update, **kwargs)
    return update

"""A TensorDict-free TD3 update that computes exactly what TorchRL's ``TD3Loss`` computes.

:class:`FastTD3Update` runs the update of :func:`deepsea_rl.agent.make_update_fn` (critic step;
on actor steps also the actor step and the Polyak target update) straight on the parameter
tensors that the :class:`~torchrl.objectives.TD3Loss` owns, with the optimizers and the
:class:`~torchrl.objectives.SoftUpdate` built for it. It is a drop-in for the TorchRL update
(``algo.update_impl: fast``, the default; ``torchrl`` keeps the original) and writes the same
tensors, so checkpoints, the collector's policy and ``loss.state_dict()`` are unchanged.

What it computes, term by term the same as :meth:`TD3Loss.value_loss` /
:meth:`deepsea_rl.td3_parts.FirstCriticTD3Loss.actor_loss` with the TD(0) estimator:

- smoothing noise ``clamp(randn_like(action) · policy_noise, ±noise_clip)`` drawn first, from
  the global torch RNG, exactly as ``value_loss`` draws it ("computing early for reprod");
- ``a' = clamp(π'(s') + noise, min_action, max_action)`` with the target actor;
- ``y = r + γ^k · (~terminal).int() · min_i Q'_i(s', a')`` with ``k = steps_to_next_obs`` (the
  estimator's own ``gamma`` tensor, the same operations in the same order as
  ``td0_return_estimate``);
- critic loss ``mean_b Σ_i distance_loss(Q_i(s, a), y)`` (``l2`` / ``l1`` / ``smooth_l1``, via
  TorchRL's ``distance_loss``), actor loss ``-mean_b Q_1(s, π(s))`` with the critic detached;
- Polyak ``θ' ← lerp(θ', θ, 1 − updater.eps)`` over all target tensors in one
  ``torch._foreach_lerp_`` (``SoftUpdate._step`` is the per-tensor ``lerp_``).

The twin critics are evaluated with batched matmuls on the stacked ``[num_critics, ...]``
parameters instead of ``torch.vmap`` over a TensorDict module, the actor with plain
``F.linear``; there is no TensorDict clone/select/expand/``step_mdp`` in the loop.
``tests/test_fast_update.py`` checks against the TorchRL path, from the same state, batches
and RNG state, that losses, gradients, Q / target means and every parameter, target and Adam
state after several updates agree.

Supported networks: (nested) ``nn.Sequential`` stacks of ``Linear``, ``LayerNorm``, ``ReLU``,
``Tanh``, ``Identity``, :class:`deepsea_rl.td3_parts.ScaledTanh` and
:class:`deepsea_rl.td3_parts.TieSides`, :class:`~deepsea_rl.td3_parts.MirrorIn` /
:class:`~deepsea_rl.td3_parts.MirrorOut`, :class:`~deepsea_rl.td3_parts.ObstacleFreeMirror` (what
:func:`~deepsea_rl.agent.make_actor` / :func:`~deepsea_rl.agent.make_critics` build); the
critic module must concatenate its inputs (TorchRL's ``MLP``). Anything else raises
``ValueError`` at construction (use ``update_impl: torchrl``). Loss masks are not supported (a
batch carrying one is refused). A batch with ``priority_weight`` (prioritized replay,
``algo.per_alpha > 0``) gets TorchRL's weighted means ``Σ w·l / Σ w`` for both losses, as
``TD3Loss`` reduces them, and ``__call__`` writes the new priorities
``td_error = max_i |Q_i(s, a) − y|`` into it.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from tensordict import TensorDictBase
from torch import nn
from torchrl.modules import MLP
from torchrl.objectives import SoftUpdate, TD3Loss
from torchrl.objectives.utils import distance_loss
from torchrl.objectives.value import TD0Estimator

from deepsea_rl.td3_parts import (
    FirstCriticTD3Loss,
    MirrorIn,
    MirrorOut,
    ObstacleFreeMirror,
    ScaledTanh,
    TieSides,
    mirror_mean,
    mirror_pair,
)

__all__ = ["FastTD3Update"]

Op = tuple  # ("linear", w, b) | ("layer_norm", w, b, shape, eps) | ("relu",) | ("tanh", s, o)
_REFUSED_KEYS = (("collector", "mask"), "shifted_valid")


def _leaf_ops(module: nn.Module, prefix: tuple[str, ...]) -> list[tuple]:
    """``module`` as a flat list of ``(kind, key_prefix, module)`` in forward order."""
    if isinstance(module, nn.Sequential):
        out: list[tuple] = []
        for name, child in module.named_children():
            out += _leaf_ops(child, (*prefix, name))
        return out
    if isinstance(module, nn.Linear):
        return [("linear", prefix, module)]
    if isinstance(module, nn.LayerNorm):
        if not module.elementwise_affine or module.bias is None:
            raise ValueError(f"FastTD3Update: unsupported LayerNorm {module}")
        return [("layer_norm", prefix, module)]
    if isinstance(module, nn.ReLU):
        return [("relu", prefix, module)]
    if isinstance(module, nn.Tanh):
        return [("tanh", prefix, module)]
    if isinstance(module, ScaledTanh):
        return [("scaled_tanh", prefix, module)]
    if isinstance(module, TieSides):
        return [("tie_sides", prefix, module)]
    if isinstance(module, MirrorIn):
        return [("mirror_in", prefix, module)]
    if isinstance(module, MirrorOut):
        return [("mirror_out", prefix, module)]
    if isinstance(module, ObstacleFreeMirror):
        return [("mirror_free", prefix, module)]
    if isinstance(module, nn.Identity):
        return []
    raise ValueError(
        f"FastTD3Update: unsupported layer {type(module).__name__} (use algo.update_impl=torchrl)"
    )


def _weighted_mean(x: torch.Tensor, weight: torch.Tensor | None) -> torch.Tensor:
    """``x.mean()``, or TorchRL's weighted mean ``(x · w).sum() / w.sum()`` (``_reduce``)."""
    if weight is None:
        return x.mean()
    return (x * weight).sum() / weight.sum()


def _plan(td_module: nn.Module, params: TensorDictBase) -> list[Op]:
    """Forward plan of a ``TensorDictModule``'s network reading its weights from ``params``."""
    return _plan_of(td_module.module, ("module",), params)


def _plan_of(module: nn.Module, prefix: tuple[str, ...], params: TensorDictBase) -> list[Op]:
    """Forward plan of ``module`` (at ``prefix`` in ``params``)."""
    plan: list[Op] = []
    for kind, pre, mod in _leaf_ops(module, prefix):
        if kind == "mirror_free":  # td3_parts.ObstacleFreeMirror: a nested plan of its net
            plan.append(("mirror_free", _plan_of(mod.net, (*pre, "net"), params)))
        elif kind == "linear":
            bias = params.get((*pre, "bias")) if mod.bias is not None else None
            plan.append(("linear", params.get((*pre, "weight")), bias))
        elif kind == "layer_norm":
            w, b = params.get((*pre, "weight")), params.get((*pre, "bias"))
            plan.append(("layer_norm", w, b, tuple(mod.normalized_shape), mod.eps))
        elif kind == "relu":
            plan.append(("relu",))
        elif kind == "tanh":
            plan.append(("tanh", 1.0, 0.0))
        elif kind in ("tie_sides", "mirror_in", "mirror_out"):
            plan.append((kind,))
        else:
            plan.append(("tanh", float(mod.scale), float(mod.offset)))
    return plan


def _run(plan: Sequence[Op], x: torch.Tensor, detach: bool = False) -> torch.Tensor:
    """Plain (unstacked) forward; ``detach=True`` uses detached weights (no weight grads)."""
    for op in plan:
        kind = op[0]
        if kind == "linear":
            w, b = op[1], op[2]
            if detach:
                w, b = w.detach(), None if b is None else b.detach()
            x = F.linear(x, w, b)
        elif kind == "relu":
            x = torch.relu_(x)
        elif kind == "layer_norm":
            w, b = (op[1].detach(), op[2].detach()) if detach else (op[1], op[2])
            x = F.layer_norm(x, op[3], w, b, op[4])
        elif kind == "tie_sides":  # agent.TieSides: [left, right] -> [l, l, r, r]
            x = x.repeat_interleave(2, dim=-1)
        elif kind == "mirror_in":  # td3_parts.MirrorIn
            x = mirror_pair(x)
        elif kind == "mirror_out":  # td3_parts.MirrorOut
            x = mirror_mean(x)
        elif kind == "mirror_free":  # td3_parts.ObstacleFreeMirror
            x = ObstacleFreeMirror.combine(x, _run(op[1], mirror_pair(x), detach))
        else:
            x = torch.tanh(x)
            if op[1] != 1.0 or op[2] != 0.0:
                x = op[2] + op[1] * x
    return x


def _run_first(plan: Sequence[Op], x: torch.Tensor) -> torch.Tensor:
    """Forward of the first critic of a stacked plan with detached weights (actor loss)."""
    for op in plan:
        kind = op[0]
        if kind == "linear":
            b = None if op[2] is None else op[2].detach()[0]
            x = F.linear(x, op[1].detach()[0], b)
        elif kind == "relu":
            x = torch.relu_(x)
        elif kind == "layer_norm":
            x = F.layer_norm(x, op[3], op[1].detach()[0], op[2].detach()[0], op[4])
        else:
            x = torch.tanh(x)
            if op[1] != 1.0 or op[2] != 0.0:
                x = op[2] + op[1] * x
    return x


def _run_stacked(plan: Sequence[Op], x: torch.Tensor, n: int) -> torch.Tensor:
    """All ``n`` stacked critics on the same input ``x [B, in]`` -> ``[n, B, out]``."""
    x = x.expand(n, *x.shape)
    for op in plan:
        kind = op[0]
        if kind == "linear":
            w, b = op[1], op[2]
            if b is None:
                x = torch.bmm(x, w.transpose(-1, -2))
            else:
                x = torch.baddbmm(b.unsqueeze(-2), x, w.transpose(-1, -2))
        elif kind == "relu":
            x = torch.relu_(x)
        elif kind == "layer_norm":
            x = F.layer_norm(x, op[3], None, None, op[4])
            # TorchRL's vmapped LayerNorm rounds as (x * w) + b; add_ in place saves a tensor
            x = (x * op[1].unsqueeze(-2)).add_(op[2].unsqueeze(-2))
        else:
            x = torch.tanh(x)
            if op[1] != 1.0 or op[2] != 0.0:
                x = op[2] + op[1] * x
    return x


class FastTD3Update:
    """``update(batch, update_actor) -> (loss_qvalue, loss_actor, q_value, target_value)``.

    Same contract as the callable of :func:`deepsea_rl.agent.make_update_fn`; ``batch`` is a
    TensorDict with the replay buffer's keys, or use :meth:`step` with the tensors.
    """

    def __init__(
        self,
        loss: TD3Loss,
        actor_optimizer: torch.optim.Optimizer,
        critic_optimizer: torch.optim.Optimizer,
        target_updater: SoftUpdate,
    ) -> None:
        if not isinstance(loss, FirstCriticTD3Loss):
            raise ValueError("FastTD3Update needs the loss of deepsea_rl.agent.make_td3_loss")
        if not isinstance(target_updater, SoftUpdate):
            raise ValueError("FastTD3Update needs a SoftUpdate target updater")
        est = loss.value_estimator
        if not isinstance(est, TD0Estimator) or getattr(est, "average_rewards", False):
            raise ValueError("FastTD3Update reproduces the TD(0) estimator only")
        if loss.reduction != "mean":
            raise ValueError(f"FastTD3Update needs reduction='mean', got {loss.reduction!r}")
        if not isinstance(loss.qvalue_network.module, MLP):
            raise ValueError("FastTD3Update needs a TorchRL MLP critic (it concatenates inputs)")
        self.loss = loss
        self.actor_optimizer = actor_optimizer
        self.critic_optimizer = critic_optimizer
        self.num_critics = int(loss.num_qvalue_nets)
        self.actor_plan = _plan(loss.actor_network, loss.actor_network_params)
        self.target_actor_plan = _plan(loss.actor_network, loss.target_actor_network_params)
        self.critic_plan = _plan(loss.qvalue_network, loss.qvalue_network_params)
        self.target_critic_plan = _plan(loss.qvalue_network, loss.target_qvalue_network_params)
        keys = loss.tensor_keys
        self.obs_key = loss.actor_network.in_keys
        self.critic_keys = loss.qvalue_network.in_keys
        if list(self.obs_key) != ["observation"] or keys.action != "action":
            raise ValueError("FastTD3Update expects actor in_keys ['observation'] and 'action'")
        if list(self.critic_keys) != ["observation", "action"]:
            raise ValueError("FastTD3Update expects critic in_keys ['observation', 'action']")
        self.reward_key = ("next", est.tensor_keys.reward)
        self.terminal_key = ("next", est.tensor_keys.terminated)
        self.steps_key = est.tensor_keys.steps_to_next_obs
        self.policy_noise = loss.policy_noise
        self.noise_clip = loss.noise_clip
        self.loss_function = loss.loss_function
        # Polyak: every target tensor with its source, as SoftUpdate pairs them.
        src, dst = [], []
        for key, source in target_updater._sources.items():
            target = target_updater._targets.get(f"target_{key}")
            for k in source.keys(True, True):
                src.append(source.get(k).data)
                dst.append(target.get(k).data)
        self.polyak_src, self.polyak_dst = src, dst
        self.polyak_weight = 1 - target_updater.eps
        self.last_td_error: torch.Tensor | None = None
        self._checked = False

    # ------------------------------------------------------------------ pieces
    def critic_loss(
        self,
        obs: torch.Tensor,
        act: torch.Tensor,
        reward: torch.Tensor,
        next_obs: torch.Tensor,
        terminal: torch.Tensor,
        steps: torch.Tensor | None,
        weight: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(loss_qvalue, pred_value [n, B], target_value [B])`` as ``TD3Loss.value_loss``
        (weighted by ``weight [B]`` when given)."""
        loss = self.loss
        noise = (torch.randn_like(act) * self.policy_noise).clamp(-self.noise_clip, self.noise_clip)
        with torch.no_grad():
            next_action = (_run(self.target_actor_plan, next_obs) + noise).clamp(
                loss.min_action, loss.max_action
            )
            x = torch.cat([next_obs, next_action], -1)
            next_q = _run_stacked(self.target_critic_plan, x, self.num_critics).squeeze(-1)
            next_value = next_q.min(0)[0].unsqueeze(-1)
            gamma = loss.value_estimator.gamma
            if gamma.device != reward.device:
                gamma = loss.value_estimator.gamma = gamma.to(reward.device)
            if steps is not None:
                gamma = gamma ** steps.view_as(reward)
            not_terminated = (~terminal).int()
            target = (reward + gamma * not_terminated * next_value).squeeze(-1)
        current = _run_stacked(self.critic_plan, torch.cat([obs, act], -1), self.num_critics)
        current = current.squeeze(-1)
        loss_q = distance_loss(current, target.expand_as(current), self.loss_function).sum(0)
        return _weighted_mean(loss_q, weight), current.detach(), target

    def actor_loss(self, obs: torch.Tensor, weight: torch.Tensor | None = None) -> torch.Tensor:
        """``-mean Q_1(s, π(s))`` with the critic's weights detached (weighted by ``weight``)."""
        action = _run(self.actor_plan, obs)
        q = _run_first(self.critic_plan, torch.cat([obs, action], -1)).squeeze(-1)
        return _weighted_mean(-q, weight)

    def step(
        self,
        obs: torch.Tensor,
        act: torch.Tensor,
        reward: torch.Tensor,
        next_obs: torch.Tensor,
        terminal: torch.Tensor,
        steps: torch.Tensor | None,
        update_actor: bool,
        weight: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """One TD3 update from tensors; returns detached ``(lq, la, q, target)`` means.

        With ``weight`` (importance weights ``[B]`` of a prioritized batch) both losses are
        weighted means and :attr:`last_td_error` holds the rows' new priorities
        ``max_i |Q_i(s, a) − y|`` (``[B]``, before this update's step).
        """
        loss_q, pred, target = self.critic_loss(obs, act, reward, next_obs, terminal, steps, weight)
        if weight is not None:
            self.last_td_error = (pred - target).pow(2).max(0)[0].sqrt()  # as TorchRL's td_error
        self.critic_optimizer.zero_grad(set_to_none=True)
        loss_q.backward()
        self.critic_optimizer.step()
        if update_actor:
            loss_a = self.actor_loss(obs, weight)
            self.actor_optimizer.zero_grad(set_to_none=True)
            loss_a.backward()
            self.actor_optimizer.step()
            with torch.no_grad():
                torch._foreach_lerp_(self.polyak_dst, self.polyak_src, self.polyak_weight)
            loss_a = loss_a.detach()
        else:
            loss_a = torch.zeros_like(loss_q.detach())
        return loss_q.detach(), loss_a, pred.mean(), target.mean()

    def unpack(self, batch: TensorDictBase) -> tuple[torch.Tensor, ...]:
        """``(obs, act, reward, next_obs, terminal, steps)`` of a replay batch."""
        if not self._checked:
            keys = set(batch.keys(True))
            bad = [k for k in _REFUSED_KEYS if k in keys]
            if bad:
                raise ValueError(f"FastTD3Update does not support masks / weights: {bad}")
            self._checked = True
        return (
            batch.get("observation"),
            batch.get("action"),
            batch.get(self.reward_key),
            batch.get(("next", "observation")),
            batch.get(self.terminal_key),
            batch.get(self.steps_key, None),
        )

    def __call__(
        self, batch: TensorDictBase, update_actor: bool
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        weight = batch.get("priority_weight", None)
        out = self.step(*self.unpack(batch), update_actor, weight)
        if weight is not None:
            batch.set("td_error", self.last_td_error)
        return out

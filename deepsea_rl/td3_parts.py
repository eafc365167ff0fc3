"""Network layers and the TD3 loss class shared by :mod:`deepsea_rl.agent` and
:mod:`deepsea_rl.fast_td3`.

They live here so that neither of those two modules imports the other's internals:
``agent`` builds the networks and the loss from these pieces and picks the update
implementation (importing :class:`~deepsea_rl.fast_td3.FastTD3Update`), while ``fast_td3`` only
needs to recognise the pieces it re-implements. Everything is re-exported by
:mod:`deepsea_rl.agent` (``from deepsea_rl.agent import TieSides`` keeps working).
"""

from __future__ import annotations

import math

import torch
from tensordict import TensorDictBase
from torch import nn
from torchrl.objectives import TD3Loss

from deepsea_rl.train_config import BALANCE_BEARING, check_bearing_band, is_throttle_mode

__all__ = [
    "FirstCriticTD3Loss",
    "MirrorIn",
    "MirrorOut",
    "ObstacleFreeMirror",
    "ScaledTanh",
    "BALANCE_BEARING",
    "ThrottleOffObstacles",
    "TieSides",
    "balance_sides",
    "bend_weight",
    "check_bearing_band",
    "check_throttle_mode",
    "full_throttle",
    "mirror_action",
    "mirror_mean",
    "mirror_observation",
    "mirror_pair",
    "no_obstacle_detected",
    "padded_rows",
    "rows_forward",
    "swap_tracks_action",
    "swap_tracks_observation",
    "throttle_up",
]


class ScaledTanh(nn.Module):
    """``tanh`` mapped affinely onto ``[low, high]`` (plain ``tanh`` for ``[-1, 1]``)."""

    def __init__(self, low: float, high: float) -> None:
        super().__init__()
        if not low < high:
            raise ValueError(f"action_low must be < action_high, got {low}, {high}")
        self.scale = (high - low) / 2.0
        self.offset = (high + low) / 2.0

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = torch.tanh(x)
        if self.scale == 1.0 and self.offset == 0.0:
            return y
        return self.offset + self.scale * y

    def extra_repr(self) -> str:
        return f"low={self.offset - self.scale}, high={self.offset + self.scale}"


class TieSides(nn.Module):
    """``[left, right] -> [left, left, right, right]``: one command per side (L1 L2 R1 R2)."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x.repeat_interleave(2, dim=-1)


def mirror_observation(obs: torch.Tensor) -> torch.Tensor:
    """The SPEC §2.3 observation of the left-right mirrored situation (last dim of 12, or
    12 + 2 (k - 1) with further obstacles observed).

    Mirroring the world about the robot's axis swaps the sides and negates the signed angles:
    ``φ_RT -> -φ_RT``, ``φ_RO -> -φ_RO``, ``V_L <-> V_R``, ``A_ω -> -A_ω``, slips
    ``(L1, L2) <-> (R1, R2)``; distances and ``A_x`` stay. With no obstacle detected
    (``D_RO`` at the detection radius, normalised value 1) ``φ_RO`` is the fixed π/2 of SPEC
    §2.2, not a bearing, so it stays too; each further obstacle's ``(D, φ)`` pair is treated
    the same way. Applying it twice gives ``obs`` back.
    (With ``noise.nearest_by_true_distance=true`` a detected obstacle can read exactly 30 m;
    it is then treated as not detected here, a boundary case of that evidence switch only.)
    """
    x = obs
    phi_ro = x[..., 3:4]
    phi_ro = torch.where(no_obstacle_detected(x), phi_ro, -phi_ro)
    parts = [
        x[..., 0:2],
        -x[..., 2:3],
        phi_ro,
        x[..., 5:6],
        x[..., 4:5],
        x[..., 6:7],
        -x[..., 7:8],
        x[..., 10:12],
        x[..., 8:10],
    ]
    if x.shape[-1] > 12:  # further obstacles: (D, φ) pairs, φ negated where detected
        more = x[..., 12:].unflatten(-1, (-1, 2))
        d, phi = more[..., 0], more[..., 1]
        phi = torch.where(d >= 1.0, phi, -phi)
        parts.append(torch.stack((d, phi), dim=-1).flatten(-2))
    return torch.cat(parts, dim=-1)


def mirror_action(action: torch.Tensor) -> torch.Tensor:
    """``(L1, L2, R1, R2) -> (R1, R2, L1, L2)``: the track commands of the mirrored robot."""
    return torch.cat((action[..., 2:4], action[..., 0:2]), dim=-1)


def swap_tracks_observation(obs: torch.Tensor) -> torch.Tensor:
    """The observation with the front and rear track of each side swapped (last dim of 12, or
    more: the further obstacles' values stay).

    Only the slips ``(L1, L2, R1, R2) -> (L2, L1, R2, R1)`` move: the side speeds, the
    accelerations and the geometry see side sums only. The physics treats the two tracks of a
    side alike (same load and contact, ``tests/test_dynamics.py``), so this is an exact symmetry
    of the task, as the left-right mirror is.
    """
    return torch.cat((obs[..., :8], obs[..., [9, 8, 11, 10]], obs[..., 12:]), dim=-1)


def swap_tracks_action(action: torch.Tensor) -> torch.Tensor:
    """``(L1, L2, R1, R2) -> (L2, L1, R2, R1)``: the commands of the front/rear-swapped robot."""
    return action[..., [1, 0, 3, 2]]


def mirror_pair(obs: torch.Tensor) -> torch.Tensor:
    """``[..., 12] -> [2, ..., 12]``: the observation and its mirror image, stacked first."""
    return torch.stack((obs, mirror_observation(obs)), dim=0)


def mirror_mean(y: torch.Tensor) -> torch.Tensor:
    """``[2, ..., 4] -> [..., 4]``: the mean of an action and the mirror of the mirrored one."""
    return 0.5 * (y[0] + mirror_action(y[1]))


class MirrorIn(nn.Module):
    """``obs [..., 12] -> [2, ..., 12]``: the observation and its mirror image, stacked first.

    With :class:`MirrorOut` at the end of the actor, the network ``f`` becomes the
    left-right equivariant policy ``π(s) = (f(s) + mirror(f(mirror(s)))) / 2``, so that
    ``π(mirror(s)) = mirror(π(s))`` holds exactly (SPEC §1.3's robot and §2's sensors are
    symmetric): a mirror-symmetric situation gets equal commands on both sides.
    """

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return mirror_pair(x)


class MirrorOut(nn.Module):
    """``[2, ..., 4] -> [..., 4]``: the mean of the action and the mirror of the mirrored one."""

    def forward(self, y: torch.Tensor) -> torch.Tensor:
        return mirror_mean(y)


def no_obstacle_detected(obs: torch.Tensor) -> torch.Tensor:
    """``[..., 1]`` bool: the observation's ``D_RO`` is at the detection radius (SPEC §2.2)."""
    return obs[..., 1:2] >= 1.0


#: Fewest rows :func:`rows_forward` hands to a network (see there).
MIN_FORWARD_ROWS = 16


def rows_forward(net: nn.Module, x: torch.Tensor, rows: torch.Tensor) -> torch.Tensor:
    """``net(x[rows])`` for a row-wise network (an MLP), computed on at least
    :data:`MIN_FORWARD_ROWS` rows of ``x`` where it has that many.

    A float32 matmul on a handful of rows can take another kernel than on many (on this
    project's x86 CPUs fewer than 7 rows differ from a large batch in the last bit), so a
    small selection is padded with other rows of ``x`` and the padding dropped again: the
    selected rows then get the same numbers as inside one large batch. ``rows``: bool ``[N]``.
    """
    keep = padded_rows(rows)
    return net(x[keep])[rows[keep]]


def padded_rows(rows: torch.Tensor) -> torch.Tensor:
    """``rows`` (bool ``[N]``), or where it selects fewer than ``min(MIN_FORWARD_ROWS, N)``
    rows, ``rows`` with the first :data:`MIN_FORWARD_ROWS` rows added."""
    n = rows.shape[0]
    if int(rows.sum()) >= min(MIN_FORWARD_ROWS, n):
        return rows
    keep = rows.clone()
    keep[:MIN_FORWARD_ROWS] = True
    return keep


class ObstacleFreeMirror(nn.Module):
    """The actor ``net`` made left-right equivariant where no obstacle is detected.

    ``π(s) = (f(s) + mirror(f(mirror(s)))) / 2`` while no obstacle is in range (path following:
    a symmetric situation gets equal commands per side, so no steering bias can be learned),
    ``π(s) = f(s)`` once one is: passing an obstacle that sits dead ahead needs a choice of side,
    which an equivariant policy cannot make (the state is its own mirror image, so the actor
    must drive straight at it; measured in docs/experiments.md).
    """

    def __init__(self, net: nn.Module) -> None:
        super().__init__()
        self.net = net
        #: acting (CPU, no grad): run the mirrored half on the obstacle-free rows only
        self.subset_rows = True

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        acting = self.subset_rows and x.device.type == "cpu" and not torch.is_grad_enabled()
        small = x.numel() < MIN_FORWARD_ROWS * x.shape[-1]
        if not acting or small or torch.compiler.is_compiling():
            return self.combine(x, self.net(mirror_pair(x)))
        # acting on CPU (collection, validation, evaluation): the mirrored half only on the rows
        # that use it; the same numbers as the stacked call (rows_forward), less work at obstacles
        flat = x.reshape(-1, x.shape[-1])
        y = self.net(flat)
        free = no_obstacle_detected(flat).squeeze(-1)
        if bool(free.any()):
            y_m = rows_forward(self.net, mirror_observation(flat), free)
            y = y.index_put((free,), 0.5 * (y[free] + mirror_action(y_m)))
        return y.reshape(*x.shape[:-1], y.shape[-1])

    @staticmethod
    def combine(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        """The action from the observation ``x`` and the net's outputs ``y`` on its mirror pair."""
        return torch.where(no_obstacle_detected(x), mirror_mean(y), y[0])


def check_throttle_mode(mode: object) -> bool | str:
    """``mode`` if it is a throttle mode (``False``, ``True``, ``"balanced"``); else ValueError."""
    if not is_throttle_mode(mode):
        raise ValueError(f"throttle must be true, false or balanced, got {mode!r}")
    return mode  # type: ignore[return-value]


def bend_weight(obs: torch.Tensor, lo: float, hi: float) -> torch.Tensor:
    """``[..., 1]``: 1 while the observed ``|φ_RT| <= lo``, linearly down to 0 at ``hi`` (rad)."""
    phi = (obs[..., 2:3] * math.pi).abs()  # the observation holds phi_RT / pi (SPEC §2.2)
    return ((hi - phi) / (hi - lo)).clamp(0.0, 1.0)


def balance_sides(obs: torch.Tensor, action: torch.Tensor, lo: float, hi: float) -> torch.Tensor:
    """Each side's two tracks moved toward their mean action by :func:`bend_weight`.

    ``a + w (m - a)`` with ``m`` the per-side mean (order L1 L2 R1 R2): the sum per side, and so
    the differential between the sides, is kept; full balance on straight stretches
    (``|φ_RT| <= lo``), the actor's own per-track steering in bends (beyond ``hi``).
    """
    mean = action.unflatten(-1, (2, 2)).mean(-1).repeat_interleave(2, dim=-1)
    return action + bend_weight(obs, lo, hi) * (mean - action)


class ThrottleOffObstacles(nn.Module):
    """The actor ``net`` driven at full throttle while no obstacle is detected.

    ``a' = a + (1 - max_k a_k)`` on the rows whose observation detects no obstacle (all four
    track actions raised by the same amount until the largest is 1: the same differential
    command, so about the same yaw rate, at the highest forward speed that keeps it), ``a``
    elsewhere. ``a'`` stays in ``[-1, 1]`` for ``a`` in it. With ``balance=(lo, hi)`` (the
    ``"balanced"`` mode) the free rows are first side-balanced (:func:`balance_sides`), so a slow
    track no longer holds its side's speed down on straight stretches. Row-wise and
    parameter-free: a deployment transform (``train.deploy_throttle``), since Eq. 15 pays little
    for speed and the learned actors drive below what the tracks give (docs/experiments.md,
    "Full throttle off obstacles at deployment").
    """

    def __init__(self, net: nn.Module, balance: tuple[float, float] | None = None) -> None:
        super().__init__()
        self.net = net
        self.balance = None if balance is None else check_bearing_band(balance)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        a = self.net(x)
        if self.balance is None:
            return throttle_up(x, a)
        balanced = full_throttle(balance_sides(x, a, *self.balance))
        return torch.where(no_obstacle_detected(x), balanced, a)

    def extra_repr(self) -> str:
        return "" if self.balance is None else f"balance={self.balance}"


def full_throttle(action: torch.Tensor) -> torch.Tensor:
    """``action + (1 - max_k action_k)``: every row shifted until its largest action is 1."""
    return action + (1.0 - action.amax(dim=-1, keepdim=True))


def throttle_up(obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
    """``action + (1 - max_k action_k)`` where ``obs`` detects no obstacle, ``action`` elsewhere."""
    return torch.where(no_obstacle_detected(obs), full_throttle(action), action)


class FirstCriticTD3Loss(TD3Loss):
    """TorchRL's ``TD3Loss`` whose actor loss evaluates only the first critic.

    Fujimoto et al.'s actor loss is ``-Q_1(s, π(s))``; TorchRL computes both critics and keeps
    the first, so this saves one critic forward/backward per actor step (same value, same
    gradients).
    """

    def actor_loss(self, tensordict: TensorDictBase) -> tuple[torch.Tensor, dict]:
        td = tensordict.select(*self.actor_network.in_keys, strict=False)
        with self.actor_network_params.to_module(self.actor_network, preserve_module_state=False):
            td = self.actor_network(td)
        td = td.select(*self.qvalue_network.in_keys, strict=False)
        first = self._cached_detach_qvalue_network_params[0]
        with first.to_module(self.qvalue_network, preserve_module_state=False):
            q = self.qvalue_network(td).get(self.tensor_keys.state_action_value).squeeze(-1)
        weights = self._maybe_get_priority_weight(tensordict)  # prioritized replay, as TD3Loss
        loss = self._reduce_loss(-q, tensordict=tensordict, weights=weights)
        return loss, {"state_action_value_actor": q.detach()}

"""Replay buffer with the Dynamic Multi-Step Update (DMSU) n-step transform (SPEC §5).

The collector hands batches of shape ``[num_envs, T]`` (time last). On ``extend`` the
buffer runs TorchRL's :class:`~torchrl.envs.transforms.MultiStepTransform` on them (it
keeps the last ``n`` steps of every env across calls, so a window may span two
consecutive collector batches) and stores the result flattened to ``[num_envs * T']``.

What one stored transition ``t`` holds (Eqs. 17–18), with ``k`` the steps summed:

- ``("next", "reward")`` = ``Σ_{j<k} γ^j r_{t+j}``, the window cut after the first ``done``
  (``k = n`` when no episode end falls inside the window);
- ``("next", "observation")``, ``("next", "terminal")``, ``("next", "terminated")``,
  ``("next", "truncated")`` and every info entry come from step ``t + k - 1`` (window end);
- ``("next", "done")`` stays the one of step ``t`` (it only cuts windows);
- ``"steps_to_next_obs"`` = ``k``; the TD3 loss's TD(0) estimator reads it and bootstraps
  with ``γ^k · (1 − terminal) · min_i Q'_i``: no bootstrap after a termination, ``γ^k``
  after a truncation, plain one-step TD3 when ``n = 1``.

TorchRL 0.15 pitfall: with its default ``done_keys`` (``done``, ``truncated``,
``terminated``) the transform leaves ``terminated`` at the window *start*, so a
termination inside the window is bootstrapped through. ``done_keys=["done"]`` gathers every
flag but ``done`` at the window end. ``tests/test_nstep.py`` pins both behaviours.
"""

from __future__ import annotations

import contextlib
from collections.abc import Sequence

import torch
from tensordict import NestedKey, TensorDict, TensorDictBase
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.data.replay_buffers.samplers import RandomSampler, Sampler
from torchrl.data.replay_buffers.storages import Storage
from torchrl.envs.transforms import MultiStepTransform

from deepsea_rl.keys import DONE, STEPS_TO_NEXT_OBS, TERMINAL
from deepsea_rl.td3_parts import (
    mirror_action,
    mirror_observation,
    no_obstacle_detected,
    swap_tracks_action,
    swap_tracks_observation,
)
from deepsea_rl.train_config import MIRROR_SCOPES

__all__ = [
    "TRAIN_KEYS",
    "DMSUTransform",
    "PrioritySampler",
    "augment_by_symmetry",
    "compute_td_target",
    "make_nstep_transform",
    "is_prioritized",
    "make_replay_buffer",
    "nstep_targets_reference",
    "sample_fields",
    "sampler_generator",
    "set_priority_beta",
    "update_priorities",
]

#: Key that cuts n-step windows (the episode ended, for any reason); alias of ``keys.DONE``.
DONE_KEY = DONE
#: Key the value target treats as terminal (ARCHITECTURE.md); alias of ``keys.TERMINAL``.
TERMINAL_KEY = TERMINAL
#: What the TD3 update reads of a sampled transition (see :func:`sample_fields`).
TRAIN_KEYS: tuple[NestedKey, ...] = (
    "observation",
    "action",
    STEPS_TO_NEXT_OBS,
    ("next", "observation"),
    ("next", "reward"),
    ("next", DONE),
    ("next", TERMINAL),
)


class DMSUTransform(MultiStepTransform):
    """``MultiStepTransform`` configured for DMSU whose output is flattened for a 1-D storage.

    Windows are cut at ``("next", done_key)``; only that key is left at the window start,
    so ``("next", terminal_key)`` is read at the window end. The transform's own
    ``"nonterminal"`` entry (``k > 1``, not a terminal flag) is dropped to avoid confusion.
    """

    def __init__(
        self,
        n_steps: int,
        gamma: float,
        *,
        done_key: NestedKey = DONE_KEY,
        terminal_key: NestedKey = TERMINAL_KEY,
        reward_key: NestedKey = "reward",
        num_envs: int | None = None,
    ) -> None:
        super().__init__(
            n_steps,
            gamma,
            reward_keys=[reward_key],
            done_key=done_key,
            done_keys=[done_key],
        )
        self.terminal_key = terminal_key
        self.num_envs = num_envs

    def _inv_call(self, tensordict: TensorDictBase) -> TensorDictBase | None:
        shape = tuple(tensordict.shape)
        if tensordict.ndim != 2 or self.num_envs not in (None, shape[0]):
            raise ValueError(
                f"expected a collector batch of shape [num_envs={self.num_envs}, T] "
                f"(time last), got {shape}"
            )
        if ("next", self.terminal_key) not in tensordict.keys(True):
            # Without it the TD(0) estimator silently falls back to ``done`` (window start).
            raise KeyError(f"collector batch lacks ('next', {self.terminal_key!r})")
        out = super()._inv_call(tensordict)
        if out is None:  # not yet more than n steps per env seen
            return None
        return out.exclude("nonterminal").reshape(-1)

    def _append_tensordict(self, data: TensorDictBase) -> TensorDictBase:
        total = super()._append_tensordict(data)
        # Own the rolling window's memory: a collector may refill its output in place.
        self._buffer = self._buffer.clone()
        return total

    def reset_window(self) -> None:
        """Forget the rolling window (call when the envs were reset outside the collector)."""
        self._buffer = None


def make_nstep_transform(nstep: int, gamma: float, num_envs: int | None = None) -> DMSUTransform:
    """Return the write-side n-step transform used by :func:`make_replay_buffer`."""
    if not 0.0 < gamma <= 1.0:
        raise ValueError(f"gamma must be in (0, 1], got {gamma}")
    return DMSUTransform(nstep, gamma, num_envs=num_envs)


def make_replay_buffer(
    capacity: int,
    batch_size: int,
    nstep: int,
    gamma: float,
    num_envs: int,
    device: str | torch.device = "cpu",
    seed: int | None = None,
    per_alpha: float = 0.0,
    per_beta: float = 0.4,
) -> TensorDictReplayBuffer:
    """Replay buffer whose ``extend`` takes ``[num_envs, T]`` collector batches.

    Uniform (Table 4) when ``per_alpha == 0``; otherwise prioritized (:class:`PrioritySampler`,
    Schaul et al. 2016): a stored transition is drawn with probability ``∝ (p + 1e-8)^per_alpha``
    of its priority ``p`` (new ones get the largest priority seen so far) and its sample carries
    ``priority_weight = (P_i / P_min)^-per_beta`` (:func:`update_priorities`,
    :func:`set_priority_beta`).

    Storage holds ``capacity`` single transitions (already n-step aggregated). ``nstep = 1``
    stores plain one-step transitions with ``steps_to_next_obs = 1``. Each env's last
    ``nstep`` steps are held back until the next ``extend`` completes their windows.
    ``extend`` refuses batches whose leading dim is not ``num_envs`` (e.g. ``[T, num_envs]``).
    ``gamma`` must be the one given to :func:`deepsea_rl.agent.make_td3_loss`.
    """
    if capacity < 1 or batch_size < 1 or num_envs < 1:
        raise ValueError(
            f"capacity, batch_size and num_envs must be >= 1, got {capacity}, {batch_size}, "
            f"{num_envs}"
        )
    if not 0.0 <= per_alpha <= 1.0 or not 0.0 <= per_beta <= 1.0:
        raise ValueError(f"per_alpha and per_beta must be in [0, 1], got {per_alpha}, {per_beta}")
    generator = None
    if seed is not None:
        generator = torch.Generator()
        generator.manual_seed(seed)
    sampler: Sampler = RandomSampler()
    if per_alpha > 0:
        sampler = PrioritySampler(capacity, per_alpha, per_beta, device=device)
    return TensorDictReplayBuffer(
        storage=LazyTensorStorage(capacity, device=device),
        sampler=sampler,
        batch_size=batch_size,
        transform=make_nstep_transform(nstep, gamma, num_envs),
        generator=generator,
    )


def sampler_generator(rb: TensorDictReplayBuffer) -> torch.Generator | None:
    """The ``torch.Generator`` the buffer samples indices with (``None``: the global RNG).

    Checkpoints save and restore its state (``get_state`` / ``set_state``) for an exact resume.
    The one place that reads TorchRL's private ``ReplayBuffer._rng``: TorchRL 0.15 has a public
    setter (``set_rng``) but no getter, and ``load_state_dict`` may swap in a new generator, so
    a reference kept from :func:`make_replay_buffer` could go stale.
    """
    return getattr(rb, "_rng", None)


class PrioritySampler(Sampler):
    """Prioritized experience replay (Schaul et al. 2016) over a 1-D storage, in plain torch.

    The semantics of TorchRL's :class:`~torchrl.data.replay_buffers.PrioritizedSampler`:
    ``update_priority(index, p)`` stores ``(p + eps)^alpha``; a new transition gets the largest
    priority seen so far; ``sample`` draws indices with probability ``P_i ∝`` the stored values
    and returns ``{"priority_weight": (P_i / P_min)^-beta}`` (1 for the least likely row).
    TorchRL's sampler keeps its sum trees in its C++ extension, which the TorchRL 0.15 wheel
    cannot load against torch 2.13 (``SumSegmentTreeFp32 is not available``), so this one draws
    with ``torch.multinomial`` from the buffer's generator: ``O(capacity)`` per draw, ~0.3 ms for
    512 of 32 000 rows (measured on this CPU under load), small beside one update.
    """

    def __init__(
        self,
        capacity: int,
        alpha: float,
        beta: float,
        eps: float = 1e-8,
        device: str | torch.device = "cpu",
    ) -> None:
        if capacity < 1 or not 0 < alpha <= 1 or not 0 <= beta <= 1 or eps <= 0:
            raise ValueError(
                f"PrioritySampler needs capacity >= 1, alpha in (0, 1], beta in [0, 1] and "
                f"eps > 0, got {capacity}, {alpha}, {beta}, {eps}"
            )
        self.alpha, self.beta, self.eps = float(alpha), float(beta), float(eps)
        self._values = torch.zeros(capacity, dtype=torch.float32, device=device)
        self._max_priority = 1.0

    def _stored(self, priority: torch.Tensor) -> torch.Tensor:
        return (priority.to(self._values) + self.eps).pow(self.alpha)

    def extend(self, index: torch.Tensor) -> None:
        """New rows get the largest priority seen so far."""
        self._values[torch.as_tensor(index, device=self._values.device)] = self._stored(
            torch.tensor(self._max_priority)
        )

    def add(self, index: int) -> None:
        self.extend(torch.as_tensor([index]))

    def update_priority(
        self,
        index: int | torch.Tensor,
        priority: float | torch.Tensor,
        *,
        storage: Storage | None = None,
    ) -> None:
        """Store ``(priority + eps)^alpha`` for the rows ``index`` (the last write of a repeated
        row wins)."""
        index = torch.as_tensor(index, dtype=torch.long, device=self._values.device).reshape(-1)
        priority = torch.as_tensor(priority).detach().to(self._values).reshape(-1)
        if priority.numel() == 1:
            priority = priority.expand(index.shape)
        if priority.shape != index.shape:
            raise ValueError(
                f"update_priority: {priority.numel()} priorities for {index.numel()} rows"
            )
        if not bool(torch.isfinite(priority).all()) or bool((priority < 0).any()):
            raise ValueError("update_priority: priorities must be finite and >= 0")
        self._max_priority = max(self._max_priority, float(priority.max()))
        self._values[index] = self._stored(priority)

    def sample(self, storage: Storage, batch_size: int) -> tuple[torch.Tensor, dict]:
        n = len(storage)
        if n == 0:
            raise RuntimeError("PrioritySampler: cannot sample from an empty buffer")
        values = self._values[:n]
        index = torch.multinomial(values, batch_size, replacement=True, generator=self._rng)
        weight = (values[index] / values.min()).pow(-self.beta)
        return index, {"priority_weight": weight}

    def state_dict(self) -> dict:
        return {
            "values": self._values.clone(),
            "max_priority": self._max_priority,
            "alpha": self.alpha,
            "beta": self.beta,
            "eps": self.eps,
        }

    def load_state_dict(self, state_dict: dict) -> None:
        values = state_dict["values"]
        if values.shape != self._values.shape:
            raise ValueError(
                f"PrioritySampler: saved priorities for {values.shape[0]} rows, this buffer "
                f"holds {self._values.shape[0]}"
            )
        self._values.copy_(values)
        self._max_priority = float(state_dict["max_priority"])
        self.alpha, self.beta = float(state_dict["alpha"]), float(state_dict["beta"])
        self.eps = float(state_dict["eps"])

    def _empty(self) -> None:
        self._values.zero_()
        self._max_priority = 1.0

    def dumps(self, path: str) -> None:
        torch.save(self.state_dict(), f"{path}/priority_sampler.pt")

    def loads(self, path: str) -> None:
        self.load_state_dict(torch.load(f"{path}/priority_sampler.pt", weights_only=True))

    def __repr__(self) -> str:
        return f"PrioritySampler(alpha={self.alpha}, beta={self.beta})"


def is_prioritized(rb: TensorDictReplayBuffer) -> bool:
    """Whether ``rb`` samples by priority (``make_replay_buffer(per_alpha > 0)``)."""
    return isinstance(rb._sampler, PrioritySampler)


def set_priority_beta(rb: TensorDictReplayBuffer, beta: float) -> None:
    """Set the importance-sampling exponent β of a prioritized buffer (annealed by training)."""
    if not 0.0 <= beta <= 1.0:
        raise ValueError(f"beta must be in [0, 1], got {beta}")
    rb._sampler.beta = float(beta)


def update_priorities(rb: TensorDictReplayBuffer, batch: TensorDictBase) -> None:
    """Write ``batch["td_error"]`` (``[B]``, set by the update) as the new priorities of the
    sampled rows ``batch["index"]`` of a prioritized buffer."""
    rb.update_priority(batch.get("index"), batch.get("td_error"))


def sample_fields(
    rb: TensorDictReplayBuffer, batch_size: int, keys: Sequence[NestedKey] = TRAIN_KEYS
) -> TensorDictBase:
    """``rb.sample(batch_size).select(*keys)``, gathering only ``keys``.

    Draws the indices with the buffer's own sampler (same RNG stream, same indices as
    ``rb.sample``) and gathers each wanted entry with ``torch.index_select``, instead of
    indexing every stored entry (``gamma``, ``original_reward``, ``index``, ...) with advanced
    indexing: ~10x less time for the ``sample_chunk * batch_size`` rows of one training chunk.
    A prioritized buffer's batch also holds the sampled ``index`` and their ``priority_weight``.
    Buffers other than a uniform :class:`RandomSampler` or a :class:`PrioritySampler` over a
    1-D :class:`LazyTensorStorage` fall back to ``rb.sample(batch_size).select(*keys)``.
    """
    storage, sampler = rb._storage, rb._sampler
    prioritized = type(sampler) is PrioritySampler
    plain = (
        (type(sampler) is RandomSampler or prioritized)
        and isinstance(storage, LazyTensorStorage)
        and getattr(storage, "ndim", 1) == 1
        and getattr(rb, "_sample_unit", None) is None
        and getattr(storage, "initialized", False)
        and isinstance(storage._storage, TensorDictBase)
        and (rb._transform is None or all(isinstance(t, DMSUTransform) for t in rb._transform))
    )
    if not plain:
        extra = ("index", "priority_weight") if prioritized else ()
        return rb.sample(batch_size).select(*keys, *extra)
    locks = [getattr(rb, name, None) for name in ("_replay_lock", "_write_lock")]
    with contextlib.ExitStack() as stack:
        for lock in locks:
            if lock is not None:
                stack.enter_context(lock)
        index, info = sampler.sample(storage, batch_size)
        data = storage._storage
        out = TensorDict({}, batch_size=[batch_size], device=data.device)
        for key in keys:
            out.set(key, torch.index_select(data.get(key), 0, index))
        if prioritized:
            out.set("index", index)
            out.set("priority_weight", info["priority_weight"].to(data.device, torch.float32))
    return out


def augment_by_symmetry(
    batch: TensorDictBase,
    mirror: float = 0.0,
    swap: float = 0.0,
    generator: torch.Generator | None = None,
    mirror_scope: str = "all",
) -> TensorDictBase:
    """Replace sampled transitions by their images under the task's symmetries (data
    augmentation, ``algo.mirror_augment`` / ``algo.track_swap_augment``); in place, returned.

    Each row of ``batch`` ``[N]`` is mirrored left-right with probability ``mirror`` and,
    independently, gets its front and rear tracks swapped with probability ``swap``. The image of
    a transition is as real as the transition: the physics, the sensors and Eqs. 11-15 are
    invariant under both maps (``tests/test_dynamics.py``, ``tests/test_env.py``), so
    ``(g(s), g(a), r, g(s'))`` with the same reward, ``k`` and flags is a transition of the
    transformed world. ``observation`` and ``("next", "observation")`` go through
    :func:`~deepsea_rl.td3_parts.mirror_observation` /
    :func:`~deepsea_rl.td3_parts.swap_tracks_observation`, ``action`` through the matching action
    map. The masks are drawn from ``generator`` (the replay sampler's, so a resume replays them);
    a probability of 0 draws nothing.

    ``mirror_scope="obstacle_free"`` mirrors only rows whose ``observation`` detects no obstacle
    (``algo.mirror_augment_scope``). With an obstacle dead ahead a mirror-symmetric critic has
    equal values for passing left and right, so its gradient along the steering direction
    vanishes at "straight on": the deterministic actor can stall there (measured in
    docs/experiments.md).
    """
    if mirror_scope not in MIRROR_SCOPES:
        raise ValueError(f"mirror_scope must be one of {MIRROR_SCOPES}, got {mirror_scope!r}")
    n = batch.shape[0]
    for prob, obs_map, act_map in (
        (mirror, mirror_observation, mirror_action),
        (swap, swap_tracks_observation, swap_tracks_action),
    ):
        if prob <= 0.0:
            continue
        pick = torch.rand(n, 1, generator=generator, device=batch.device) < prob
        if obs_map is mirror_observation and mirror_scope == "obstacle_free":
            pick = pick & no_obstacle_detected(batch.get("observation"))
        for key, fn in (
            ("observation", obs_map),
            (("next", "observation"), obs_map),
            ("action", act_map),
        ):
            x = batch.get(key)
            batch.set(key, torch.where(pick, fn(x), x))
    return batch


def compute_td_target(loss_module: torch.nn.Module, batch: TensorDictBase) -> torch.Tensor:
    """TD target ``y`` (shape ``[B]``) exactly as the TD3 loss computes it for ``batch``.

    Runs the loss's own ``value_loss`` (target actor + smoothing noise, twin target critics,
    TD(0) estimator) on a shallow copy; with ``policy_noise = 0`` the result is deterministic.
    """
    with torch.no_grad():
        _, metadata = loss_module.value_loss(batch.clone(False))
    return metadata["target_value"]


def nstep_targets_reference(
    rewards: Sequence[float],
    terminal: Sequence[bool],
    done: Sequence[bool],
    next_values: Sequence[float],
    gamma: float,
    n: int,
) -> list[float | None]:
    """Eqs. 17–18 by plain loops for one env's trajectory of ``T`` steps.

    ``next_values[t]`` is the bootstrap value of step ``t``'s next observation
    (``min_i Q'_i(s_{t+1}, π'(s_{t+1}))``). Returns one target per step; ``None`` where the
    window runs past the data without reaching an episode end.
    """
    T = len(rewards)
    targets: list[float | None] = []
    for t in range(T):
        total = 0.0
        target: float | None = None
        for j in range(n):
            s = t + j
            if s >= T:
                break
            total += gamma**j * float(rewards[s])
            if done[s] or j == n - 1:
                bootstrap = 0.0 if terminal[s] else gamma ** (j + 1) * float(next_values[s])
                target = total + bootstrap
                break
        targets.append(target)
    return targets

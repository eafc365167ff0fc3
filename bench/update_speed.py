"""TD3 update speed: our updates vs a hand-written plain-torch TD3 update, same run.

    python bench/update_speed.py                       # Table 4 sizes: batch 512, 256x256 MLPs
    python bench/update_speed.py --precision medium    # bf16 matmuls (AMX CPUs) for both
    python bench/update_speed.py --threads 2 --rounds 20 --hidden 128 128

Times, interleaved in rounds of ``--chunk`` updates (so machine load hits both alike), with min
and median ms per update:

- ``plain``: twin critics + actor + targets as ``nn.Sequential``s, two ``torch.optim.Adam``s,
  Polyak update with ``torch._foreach_lerp_`` -- what one would write by hand;
- ``plain-fused``: the same with ``torch.optim.Adam(fused=True)`` (ours uses fused Adam too);
- ``torchrl``: the TorchRL update (``algo.update_impl=torchrl``: ``TD3Loss.value_loss`` /
  ``actor_loss`` with the n-step TD(0) estimator, fused Adam, ``SoftUpdate``) on a fixed batch;
- ``fast``: the default update (``algo.update_impl=fast``, :mod:`deepsea_rl.fast_td3`: the same
  maths on the same tensors without TensorDict bookkeeping, bit-identical to ``torchrl``);
- ``fast+sample``: ``fast`` plus drawing the batch from a filled replay buffer, as the training
  loop does (one ``deepsea_rl.replay.sample_fields`` call per ``--sample-chunk`` updates);

and prints the ratios to ``plain``. ``--batch 512 1024 2048 4096`` repeats it per batch size
and prints updates/s per size. Then it times the whole collect step (TorchRL ``Collector``
on the batched env with the exploration policy) in env frames/s. Not a test.
"""

from __future__ import annotations

import argparse
import copy
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict
from torch import nn

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from deepsea_rl import keys as K  # noqa: E402


def _mlp(
    inp: int, out: int, hidden: list[int], tanh: bool = False, layer_norm: bool = False
) -> nn.Sequential:
    """Linear (+ LayerNorm) + ReLU per hidden width, then a Linear (+ Tanh) output."""
    layers: list[nn.Module] = []
    for h in hidden:
        layers += [nn.Linear(inp, h), *([nn.LayerNorm(h)] if layer_norm else []), nn.ReLU()]
        inp = h
    layers.append(nn.Linear(inp, out))
    if tanh:
        layers.append(nn.Tanh())
    return nn.Sequential(*layers)


class PlainTD3:
    """Hand-written TD3 (Fujimoto et al.) with the n-step discount ``γ^k`` per sample.

    ``layer_norm=True`` gives both critics a LayerNorm after every hidden Linear (before the
    ReLU), as ``algo.critic_layer_norm=true`` (the default) does for ours.
    """

    def __init__(
        self, hidden: list[int], gamma: float = 0.95, lr: float = 1e-4, layer_norm: bool = False
    ) -> None:
        self.actor = _mlp(12, 4, hidden, tanh=True)
        self.q1 = _mlp(16, 1, hidden, layer_norm=layer_norm)
        self.q2 = _mlp(16, 1, hidden, layer_norm=layer_norm)
        self.actor_t = copy.deepcopy(self.actor).requires_grad_(False)
        self.q1_t = copy.deepcopy(self.q1).requires_grad_(False)
        self.q2_t = copy.deepcopy(self.q2).requires_grad_(False)
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=lr)
        critic_params = [*self.q1.parameters(), *self.q2.parameters()]
        self.critic_opt = torch.optim.Adam(critic_params, lr=lr)
        self.src = [*self.actor.parameters(), *critic_params]
        self.dst = [*self.actor_t.parameters(), *self.q1_t.parameters(), *self.q2_t.parameters()]
        self.gamma = gamma

    def update(self, b: TensorDict, update_actor: bool, tau: float = 5e-4) -> torch.Tensor:
        obs, act = b["observation"], b["action"]
        nobs, rew = b["next", "observation"], b["next", "reward"]
        term, k = b["next", K.TERMINAL], b[K.STEPS_TO_NEXT_OBS]
        with torch.no_grad():
            noise = (torch.randn_like(act) * 0.2).clamp(-0.5, 0.5)
            nact = (self.actor_t(nobs) + noise).clamp(-1, 1)
            x = torch.cat([nobs, nact], -1)
            q_next = torch.min(self.q1_t(x), self.q2_t(x))
            y = rew + self.gamma ** k.unsqueeze(-1).float() * (~term) * q_next
        x = torch.cat([obs, act], -1)
        loss = ((self.q1(x) - y) ** 2).mean() + ((self.q2(x) - y) ** 2).mean()
        self.critic_opt.zero_grad(set_to_none=True)
        loss.backward()
        self.critic_opt.step()
        if update_actor:
            actor_loss = -self.q1(torch.cat([obs, self.actor(obs)], -1)).mean()
            self.actor_opt.zero_grad(set_to_none=True)
            actor_loss.backward()
            self.actor_opt.step()
            with torch.no_grad():
                torch._foreach_lerp_(self.dst, self.src, tau)
        return loss.detach()


def random_batch(n: int, seed: int = 0) -> TensorDict:
    """A TD3 training batch with the replay buffer's keys."""
    g = torch.Generator().manual_seed(seed)
    return TensorDict(
        {
            "observation": torch.rand(n, 12, generator=g) * 2 - 1,
            "action": torch.rand(n, 4, generator=g) * 2 - 1,
            K.STEPS_TO_NEXT_OBS: torch.randint(1, 6, (n,), generator=g),
            "next": {
                "observation": torch.rand(n, 12, generator=g) * 2 - 1,
                "reward": torch.randn(n, 1, generator=g),
                "done": torch.zeros(n, 1, dtype=torch.bool),
                K.TERMINAL: torch.rand(n, 1, generator=g) < 0.05,
            },
        },
        batch_size=[n],
    )


def random_rollout(num_envs: int, T: int, seed: int = 0) -> TensorDict:
    """A fake ``[num_envs, T]`` collector batch to fill the replay buffer."""
    g = torch.Generator().manual_seed(seed)
    done = torch.rand(num_envs, T, 1, generator=g) < 0.01
    return TensorDict(
        {
            "observation": torch.rand(num_envs, T, 12, generator=g) * 2 - 1,
            "action": torch.rand(num_envs, T, 4, generator=g) * 2 - 1,
            "next": {
                "observation": torch.rand(num_envs, T, 12, generator=g) * 2 - 1,
                "reward": torch.randn(num_envs, T, 1, generator=g),
                "done": done,
                K.TERMINAL: done.clone(),
            },
        },
        batch_size=[num_envs, T],
    )


def compose(overrides: list[str]):
    """conf/config.yaml composed with ``overrides``."""
    from hydra import compose as hydra_compose
    from hydra import initialize_config_dir

    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        return hydra_compose("config", overrides=overrides)


def _plain(
    args: argparse.Namespace, dev: torch.device, layer_norm: bool, fused: bool = False
) -> PlainTD3:
    torch.manual_seed(0)
    plain = PlainTD3(args.hidden, layer_norm=layer_norm)
    for m in (plain.actor, plain.q1, plain.q2, plain.actor_t, plain.q1_t, plain.q2_t):
        m.to(dev)
    if fused:
        lr = 1e-4
        plain.actor_opt = torch.optim.Adam(plain.actor.parameters(), lr=lr, fused=True)
        critic = [*plain.q1.parameters(), *plain.q2.parameters()]
        plain.critic_opt = torch.optim.Adam(critic, lr=lr, fused=True)
    return plain


def _build(args: argparse.Namespace, batch_size: int) -> tuple[Any, dict]:
    """``(components, plain config)`` of conf/config.yaml at this size, replay buffer filled."""
    from omegaconf import OmegaConf

    from deepsea_rl.training import build

    hidden = "[" + ",".join(map(str, args.hidden)) + "]"
    cfg = compose(
        [
            f"algo.actor_hidden={hidden}",
            f"algo.critic_hidden={hidden}",
            f"algo.batch_size={batch_size}",
            f"algo.num_envs={args.num_envs}",
            f"algo.steps_per_batch={args.steps_per_batch}",
            f"algo.device={args.device}",
            f"algo.matmul_precision={args.precision}",
            *args.override,
        ]
    )
    plain_cfg = OmegaConf.to_container(cfg, resolve=True)
    comp = build(plain_cfg)
    for i in range(32000 // (args.num_envs * 50) + 2):
        comp.replay_buffer.extend(random_rollout(args.num_envs, 50, seed=i).to(comp.device))
    return comp, plain_cfg


def _variants(
    args: argparse.Namespace, comp: Any, batch_size: int, layer_norm: bool
) -> dict[str, Any]:
    """name -> ``f(i)`` doing update ``i`` (the actor every other one) of that variant."""
    from deepsea_rl.agent import make_update_fn
    from deepsea_rl.replay import sample_fields

    dev, rb = comp.device, comp.replay_buffer
    upd = {
        impl: make_update_fn(
            comp.loss,
            comp.actor_optimizer,
            comp.critic_optimizer,
            comp.target_updater,
            compile=args.compile,
            impl=impl,
        )
        for impl in ("torchrl", "fast")
    }
    plain = _plain(args, dev, layer_norm)  # the same networks as ours (LayerNorm critics or not)
    plain_fused = _plain(args, dev, layer_norm, fused=True)
    batches = [random_batch(batch_size, s).to(dev) for s in range(8)]
    state = {"big": None, "j": 0}

    def sampled(i: int) -> None:
        if state["big"] is None or state["j"] >= args.sample_chunk:
            n = args.sample_chunk * batch_size
            state["big"] = sample_fields(rb, n).reshape(args.sample_chunk, batch_size)
            state["j"] = 0
        upd["fast"](state["big"][state["j"]], i % 2 == 1)
        state["j"] += 1

    return {
        "plain": lambda i: plain.update(batches[i % 8], i % 2 == 1),
        "plain-fused": lambda i: plain_fused.update(batches[i % 8], i % 2 == 1),
        "torchrl": lambda i: upd["torchrl"](batches[i % 8], i % 2 == 1),
        "fast": lambda i: upd["fast"](batches[i % 8], i % 2 == 1),
        "fast+sample": sampled,
    }


def _time_rounds(
    fns: dict[str, Any], rounds: int, chunk: int, dev: torch.device
) -> tuple[float, dict[str, list[float]]]:
    """``(warm-up s, name -> ms per update of each round)``, the variants interleaved."""
    sync = torch.cuda.synchronize if dev.type == "cuda" else (lambda: None)
    t0 = time.perf_counter()
    for f in fns.values():
        for i in range(6):
            f(i)
    sync()
    warm = time.perf_counter() - t0
    times: dict[str, list[float]] = {k: [] for k in fns}
    for _ in range(rounds):
        for name, f in fns.items():
            sync()
            t = time.perf_counter()
            for i in range(chunk):
                f(i)
            sync()
            times[name].append(1e3 * (time.perf_counter() - t) / chunk)
    return warm, times


def _print_times(
    args: argparse.Namespace, batch_size: int, dev: torch.device, warm: float, times: dict
) -> dict[str, float]:
    """Print min / median per variant and the ratios; returns the medians (ms per update)."""
    print(
        f"TD3 update, batch {batch_size}, hidden {args.hidden}, threads {args.threads}, "
        f"matmul precision {args.precision}, device {dev}, compile {args.compile}, "
        f"LayerNorm critics {args.layer_norm} "
        f"(warm-up {warm:.1f} s)"
    )
    med = {k: statistics.median(v) for k, v in times.items()}
    for name, v in times.items():
        print(
            f"  {name:12s} min {min(v):7.2f} ms  median {med[name]:7.2f} ms  "
            f"-> {1e3 / med[name]:6.0f} updates/s  ({med[name] / med['plain']:.2f}x plain)"
        )
    print(
        f"  ratio (median) fast / plain {med['fast'] / med['plain']:.2f}, "
        f"fast / plain-fused {med['fast'] / med['plain-fused']:.2f}, "
        f"torchrl / plain {med['torchrl'] / med['plain']:.2f}, "
        f"fast / torchrl {med['fast'] / med['torchrl']:.2f}, "
        f"fast+sample / plain {med['fast+sample'] / med['plain']:.2f}"
    )
    return med


def time_batch(args: argparse.Namespace, batch_size: int) -> tuple[dict, Any]:
    """Interleaved timings (ms per update) of every variant at one batch size."""
    comp, plain_cfg = _build(args, batch_size)
    args.layer_norm = bool(plain_cfg["algo"]["critic_layer_norm"])
    fns = _variants(args, comp, batch_size, args.layer_norm)
    warm, times = _time_rounds(fns, args.rounds, args.chunk, comp.device)
    med = _print_times(args, batch_size, comp.device, warm, times)
    return med, (comp, plain_cfg)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--batch", type=int, nargs="+", default=[512], help="one or more sizes")
    p.add_argument("--hidden", type=int, nargs="+", default=[256, 256])
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--precision", default="highest", choices=["highest", "high", "medium"])
    p.add_argument("--rounds", type=int, default=10)
    p.add_argument("--chunk", type=int, default=20, help="updates per timed chunk")
    p.add_argument("--sample-chunk", type=int, default=64)
    p.add_argument("--compile", action="store_true", help="torch.compile our updates")
    p.add_argument("--num-envs", type=int, default=64)
    p.add_argument("--steps-per-batch", type=int, default=8)
    p.add_argument("--collect-batches", type=int, default=20)
    p.add_argument("--skip-collect", action="store_true")
    p.add_argument("--device", default="cpu")
    p.add_argument(
        "--override",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="Hydra override for our side, repeatable (e.g. algo.critic_layer_norm=false); "
        "the plain side follows algo.critic_layer_norm",
    )
    args = p.parse_args()

    torch.set_num_threads(args.threads)
    torch.set_float32_matmul_precision(args.precision)
    summary = {}
    for bs in args.batch:
        summary[bs], (comp, plain_cfg) = time_batch(args, bs)
    if len(args.batch) > 1:
        print("updates/s (median) by batch size:")
        for bs, med in summary.items():
            row = "  ".join(f"{k} {1e3 / v:6.0f}" for k, v in med.items())
            print(f"  batch {bs:5d}: {row}  | fast/plain {med['fast'] / med['plain']:.2f}")

    from deepsea_rl.training import make_collector

    if args.skip_collect:
        return
    collector = make_collector(comp, plain_cfg, frames_done=10**9)  # no random warm-up
    it = iter(collector)
    for _ in range(3):
        next(it)
    per = []
    for _ in range(args.collect_batches):
        t = time.perf_counter()
        data = next(it)
        per.append(time.perf_counter() - t)
    collector.shutdown()
    n = data.numel()
    print(
        f"collect step ({args.num_envs} envs x {args.steps_per_batch} steps, policy + noise + "
        f"env): median {1e3 * statistics.median(per):.1f} ms per batch -> "
        f"{n / statistics.median(per):.0f} env frames/s (best {n / min(per):.0f})"
    )


if __name__ == "__main__":
    main()

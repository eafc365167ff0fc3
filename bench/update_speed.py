"""TD3 update speed: our TorchRL update vs a hand-written plain-torch TD3 update, same run.

    python bench/update_speed.py                       # Table 4 sizes: batch 512, 256x256 MLPs
    python bench/update_speed.py --precision medium    # bf16 matmuls (AMX CPUs) for both
    python bench/update_speed.py --threads 2 --rounds 20 --hidden 128 128

Times, interleaved in rounds of ``--chunk`` updates (so machine load hits both alike), with min
and median ms per update:

- ``plain``: twin critics + actor + targets as ``nn.Sequential``s, two ``torch.optim.Adam``s,
  Polyak update with ``torch._foreach_lerp_`` -- what one would write by hand;
- ``ours``: the training update (``deepsea_rl.training.build``: TorchRL ``TD3Loss`` with the
  n-step TD(0) estimator, fused Adam, ``SoftUpdate``) on a fixed batch;
- ``ours+sample``: the same plus drawing the batch from a filled replay buffer, as the training
  loop does (one ``sample`` call per ``--sample-chunk`` updates);

and prints the ratio ours / plain. Then it times the whole collect step (TorchRL ``Collector``
on the batched env with the exploration policy) in env frames/s. Not a test.
"""

from __future__ import annotations

import argparse
import copy
import statistics
import sys
import time
from pathlib import Path

import torch
from tensordict import TensorDict
from torch import nn

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


def _mlp(inp: int, out: int, hidden: list[int], tanh: bool = False) -> nn.Sequential:
    layers: list[nn.Module] = []
    for h in hidden:
        layers += [nn.Linear(inp, h), nn.ReLU()]
        inp = h
    layers.append(nn.Linear(inp, out))
    if tanh:
        layers.append(nn.Tanh())
    return nn.Sequential(*layers)


class PlainTD3:
    """Hand-written TD3 (Fujimoto et al.) with the n-step discount ``γ^k`` per sample."""

    def __init__(self, hidden: list[int], gamma: float = 0.95, lr: float = 1e-4) -> None:
        self.actor = _mlp(12, 4, hidden, tanh=True)
        self.q1, self.q2 = _mlp(16, 1, hidden), _mlp(16, 1, hidden)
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
        term, k = b["next", "terminal"], b["steps_to_next_obs"]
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
            "steps_to_next_obs": torch.randint(1, 6, (n,), generator=g),
            "next": {
                "observation": torch.rand(n, 12, generator=g) * 2 - 1,
                "reward": torch.randn(n, 1, generator=g),
                "done": torch.zeros(n, 1, dtype=torch.bool),
                "terminal": torch.rand(n, 1, generator=g) < 0.05,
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
                "terminal": done.clone(),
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


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--batch", type=int, default=512)
    p.add_argument("--hidden", type=int, nargs="+", default=[256, 256])
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--precision", default="highest", choices=["highest", "high", "medium"])
    p.add_argument("--rounds", type=int, default=10)
    p.add_argument("--chunk", type=int, default=20, help="updates per timed chunk")
    p.add_argument("--sample-chunk", type=int, default=64)
    p.add_argument("--compile", action="store_true", help="torch.compile our update")
    p.add_argument("--num-envs", type=int, default=64)
    p.add_argument("--steps-per-batch", type=int, default=8)
    p.add_argument("--collect-batches", type=int, default=20)
    p.add_argument("--skip-collect", action="store_true")
    p.add_argument("--device", default="cpu")
    args = p.parse_args()

    from omegaconf import OmegaConf

    from deepsea_rl.training import build, make_collector

    torch.set_num_threads(args.threads)
    torch.set_float32_matmul_precision(args.precision)
    hidden = "[" + ",".join(map(str, args.hidden)) + "]"
    cfg = compose(
        [
            f"algo.actor_hidden={hidden}",
            f"algo.critic_hidden={hidden}",
            f"algo.batch_size={args.batch}",
            f"algo.num_envs={args.num_envs}",
            f"algo.steps_per_batch={args.steps_per_batch}",
            f"algo.compile={str(args.compile).lower()}",
            f"algo.device={args.device}",
            f"algo.matmul_precision={args.precision}",
        ]
    )
    plain_cfg = OmegaConf.to_container(cfg, resolve=True)
    comp = build(plain_cfg)
    dev = comp.device
    rb = comp.replay_buffer
    for i in range(32000 // (args.num_envs * 50) + 2):
        rb.extend(random_rollout(args.num_envs, 50, seed=i).to(dev))
    torch.manual_seed(0)
    plain = PlainTD3(args.hidden)
    if dev.type != "cpu":
        for m in (plain.actor, plain.q1, plain.q2, plain.actor_t, plain.q1_t, plain.q2_t):
            m.to(dev)
    batches = [random_batch(args.batch, s).to(dev) for s in range(8)]
    sync = torch.cuda.synchronize if dev.type == "cuda" else (lambda: None)
    state = {"i": 0, "big": None, "j": 0}

    def ours(i: int) -> None:
        comp.update_fn(batches[i % 8], i % 2 == 1)

    def ours_sample(i: int) -> None:
        if state["big"] is None or state["j"] >= args.sample_chunk:
            n = args.sample_chunk * args.batch
            state["big"] = rb.sample(n).reshape(args.sample_chunk, args.batch)
            state["j"] = 0
        comp.update_fn(state["big"][state["j"]], i % 2 == 1)
        state["j"] += 1

    fns = {
        "plain": lambda i: plain.update(batches[i % 8], i % 2 == 1),
        "ours": ours,
        "ours+sample": ours_sample,
    }
    t0 = time.perf_counter()
    for f in fns.values():
        for i in range(6):
            f(i)
    sync()
    print(f"warm-up (incl. compile if any): {time.perf_counter() - t0:.1f} s")
    times: dict[str, list[float]] = {k: [] for k in fns}
    for _ in range(args.rounds):
        for name, f in fns.items():
            sync()
            t = time.perf_counter()
            for i in range(args.chunk):
                f(i)
            sync()
            times[name].append(1e3 * (time.perf_counter() - t) / args.chunk)
    print(
        f"TD3 update, batch {args.batch}, hidden {args.hidden}, threads {args.threads}, "
        f"matmul precision {args.precision}, device {dev}, compile {args.compile}"
    )
    med = {k: statistics.median(v) for k, v in times.items()}
    for name, v in times.items():
        print(
            f"  {name:12s} min {min(v):7.2f} ms  median {med[name]:7.2f} ms  "
            f"-> {1e3 / med[name]:6.0f} updates/s"
        )
    print(
        f"  ratio ours / plain (median): {med['ours'] / med['plain']:.2f}; "
        f"ours+sample / plain: {med['ours+sample'] / med['plain']:.2f}; "
        f"(min): {min(times['ours']) / min(times['plain']):.2f}"
    )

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

"""Does the trained critic want more speed on the test paths? dQ/da at the deployed actor.

    python docs/experiments/critic_speed_gradient.py RUN_DIR [RUN_DIR ...] [--csv OUT.csv]

Each ``RUN_DIR/checkpoints/last.pt`` must be a full training checkpoint (it holds the twin
critics). From it the online actor ``f`` is rebuilt and deployed with the obstacle-free mirror
(``train.deploy_mirror``'s default), 16 ``straight`` and 16 ``s_path`` trials (test seed 0) are
played with it, and on every state after control step 50 (the start transient left out) the
script takes ``Q = min(Q1, Q2)`` (the TD3 actor's objective uses ``Q1``; the min is the target's
view, both are printed) at the deployed action ``a`` and reports:

- ``a``: the mean track command (L1, L2, R1, R2) and the forward speed (m/s);
- ``dQ/d(a·1)``: the derivative of ``Q`` along ``(1, 1, 1, 1) / 2`` (all four tracks faster
  together), its mean and the share of states where it is positive;
- ``Q(a)``, ``Q(1)``: the value of the deployed command and of full command on all tracks.

A negative derivative means the critic prefers the robot slower there: the actor's speed is
then what the critic asks for, not a lag of the actor behind it.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch
from rows_io import print_and_save
from tensordict.nn import TensorDictModule
from torch import nn

from deepsea_rl.agent import make_actor, make_qvalue, mirror_actor
from deepsea_rl.evaluation import rollout
from deepsea_rl.scenarios import path_layouts

PATHS = ("straight", "s_path")


def _critics(loss: dict, hidden: list[int]) -> list[nn.Module]:
    """The two online critics of a checkpoint's stacked ``qvalue_network_params``."""
    prefix = "qvalue_network_params."
    out = []
    for i in range(2):
        q = make_qvalue(hidden=hidden, layer_norm=True)
        q.load_state_dict({k[len(prefix) :]: v[i] for k, v in loss.items() if k.startswith(prefix)})
        out.append(q.module.eval())
    return out


def _actor(loss: dict, hidden: list[int]) -> TensorDictModule:
    prefix = "actor_network_params."
    actor = make_actor(hidden=hidden)
    actor.load_state_dict({k[len(prefix) :]: v for k, v in loss.items() if k.startswith(prefix)})
    return actor


class _Recorder(nn.Module):
    """Passes the observation through and keeps a copy of every batch it sees."""

    def __init__(self, net: nn.Module) -> None:
        super().__init__()
        self.net = net
        self.seen: list[torch.Tensor] = []

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        self.seen.append(x.clone())
        return self.net(x)


def study(run: Path, trials: int = 16) -> list[dict]:
    data = torch.load(run / "checkpoints" / "last.pt", weights_only=False, map_location="cpu")
    if "training" not in data or "loss" not in data["training"]:
        raise SystemExit(f"{run}: last.pt holds no training state (critics)")
    algo = data["config"]["algo"]
    if not algo.get("critic_layer_norm", False):
        raise SystemExit(f"{run}: this script rebuilds LayerNorm critics only")
    loss = data["training"]["loss"]
    critics = _critics(loss, list(algo["critic_hidden"]))
    trained = _actor(loss, list(algo["actor_hidden"]))
    deployed = mirror_actor(trained, "obstacle_free")
    rec = _Recorder(deployed.module)
    deployed.module = rec
    rows = []
    for kind in PATHS:
        rec.seen.clear()
        layout = path_layouts(kind, trials, torch.Generator().manual_seed(0))
        with torch.no_grad():
            steps = rollout(deployed, layout, seed=0)
        obs = torch.stack(rec.seen, 1)[:, : steps["valid"].shape[1]]
        mask = steps["valid"].clone()
        mask[:, :50] = False
        o = obs[mask]
        with torch.no_grad():
            f_a = trained.module(o)
        for at, action in (("deployed", steps["action"][mask]), ("f", f_a)):
            rows.append(
                {
                    "run": run.name,
                    "frames": int(data.get("frames", 0)),
                    "path": kind,
                    "speed": round(float(steps["speed"][mask].mean()), 3),
                    "at": at,
                    **_gradients(critics, o, action),
                }
            )
    return rows


def _gradients(critics: list[nn.Module], o: torch.Tensor, action: torch.Tensor) -> dict:
    """Mean command, Q and its derivative along (1, 1, 1, 1) / 2 at ``action`` (see above)."""
    a = action.clone().requires_grad_(True)
    q1, q2 = (c(torch.cat([o, a], -1)).squeeze(-1) for c in critics)
    (g1,) = torch.autograd.grad(q1.sum(), a, retain_graph=True)
    (gm,) = torch.autograd.grad(torch.minimum(q1, q2).sum(), a)
    with torch.no_grad():
        full = torch.ones_like(a)
        qf = torch.minimum(*(c(torch.cat([o, full], -1)).squeeze(-1) for c in critics))
    d1, dm = g1.sum(-1) / 2.0, gm.sum(-1) / 2.0  # (1, 1, 1, 1) / 2 is a unit vector
    tracks = ("L1", "L2", "R1", "R2")
    return {
        **{f"a_{t}": round(float(action[:, i].mean()), 3) for i, t in enumerate(tracks)},
        "dQ1_d1": round(float(d1.mean()), 3),
        "dQ1_d1_pos": round(float((d1 > 0).float().mean()), 3),
        "dQmin_d1": round(float(dm.mean()), 3),
        "dQmin_d1_pos": round(float((dm > 0).float().mean()), 3),
        "Q_a": round(float(torch.minimum(q1, q2).mean()), 2),
        "Q_full": round(float(qf.mean()), 2),
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("runs", type=Path, nargs="+")
    p.add_argument("--csv", type=Path, default=None)
    p.add_argument("--trials", type=int, default=16)
    args = p.parse_args()
    torch.set_num_threads(1)
    rows = [r for run in args.runs for r in study(run, args.trials)]
    print_and_save(rows, args.csv)


if __name__ == "__main__":
    main()

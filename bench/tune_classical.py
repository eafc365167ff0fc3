"""Tune the classical baseline (``deepsea_rl.baselines.classical``) on TRAINING scenarios only.

Procedure (documented in ``docs/classical_baseline.md``):

* Stage A (heading PD law): grid over ``heading_kp`` x ``heading_kd`` on obstacle-free ``free``
  layouts (``sample_layouts("free", n, Generator(seed=1000))``), score
  ``mean_speed / 0.84 - 0.5 * mean cross-track error (m)`` from the start-target line.
* Stage B (avoidance): random search over the obstacle-model / dynamic-window gains on OPE
  layouts (seed 1001), score ``success - 2 * collision + 0.2 * mean_speed / 0.84``.
* Validation: the best few stage-B configs on fresh DTE (seed 1002) and OPE (seed 1003) layouts.

Seeds 1000-1999 are reserved for tuning; evaluation uses seed 0 and the tests seeds 3000+.
Layouts where the chosen gains fail are saved with ``save_failures`` (``--failures DIR``) and
checked with :func:`shortest_path_lengths` (grid geodesic start -> target for a disc robot of
radius R_eff) to tell unsolvable layouts from controller failures.

Usage (2 shared CPU cores: keep it small)::

    PYTHONPATH=. .venv/bin/python bench/tune_classical.py --stage all --n 256 --trials 12
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import random
import time
from pathlib import Path

import torch

from deepsea_rl.baselines.classical import (
    ClassicalGains,
    make_classical_policy,
    run_until_done,
    save_failures,
)
from deepsea_rl.config import EnvConfig, RobotParams
from deepsea_rl.env import MiningEnv
from deepsea_rl.scenarios import Layout, sample_layouts

TUNING_SEEDS = {"pd": 1000, "search": 1001, "val_dte": 1002, "val_ope": 1003}
V_MAX = 0.84  # m/s, steady full-command speed (SPEC §1.4)


def evaluate(gains: dict, scenario: str, n: int, seed: int, name: str = "classical") -> dict:
    """Run ``n`` fixed training layouts of ``scenario`` (generator ``seed``) once each."""
    layout = sample_layouts(scenario, n, torch.Generator().manual_seed(seed))
    env = MiningEnv(EnvConfig(num_envs=n, scenario=scenario), fixed_layout=layout, seed=seed)
    policy = make_classical_policy({"name": name, **gains}, env=env)
    t0 = time.time()
    res = run_until_done(env, policy)
    start, goal = layout.start[:, :2], layout.goal
    seg = goal - start
    rel = res["xy"] - start.unsqueeze(1)
    cross = (rel[..., 0] * seg[:, 1:2] - rel[..., 1] * seg[:, 0:1]).abs() / seg.norm(dim=-1)[
        :, None
    ]
    xtrack = torch.nanmean(cross, dim=1)
    return {
        "scenario": scenario,
        "seed": seed,
        "n": n,
        "success": res["goal"].float().mean().item(),
        "collision": res["collision"].float().mean().item(),
        "timeout": res["timeout"].float().mean().item(),
        "mean_speed": res["mean_speed"].mean().item(),
        "cross_track": xtrack.mean().item(),
        "seconds": time.time() - t0,
        "_result": res,
        "_layout": layout,
    }


def _public(r: dict) -> dict:
    return {k: v for k, v in r.items() if not k.startswith("_")}


def stage_pd(n: int, base: dict) -> dict:
    """Grid over the heading PD gains on obstacle-free layouts."""
    best, best_score = None, -math.inf
    for kp, kd in itertools.product((1.5, 2.5, 4.0, 6.0), (0.0, 4.0, 8.0, 16.0)):
        gains = {**base, "heading_kp": kp, "heading_kd": kd}
        r = evaluate(gains, "free", n, TUNING_SEEDS["pd"])
        score = r["mean_speed"] / V_MAX - 0.5 * r["cross_track"] - 2.0 * (1.0 - r["success"])
        print(f"PD kp={kp} kd={kd}: score {score:.4f} {_public(r)}", flush=True)
        if score > best_score:
            best, best_score = gains, score
    return best


SEARCH_SPACE = {
    "assumed_radius": (5.0, 7.5, 10.0, 12.5, 15.0),
    "safety_margin": (1.5, 2.0, 2.5, 3.0, 4.0),
    "clearance_weight": (1.0, 2.0, 4.0, 8.0),
    "horizon_s": (6.0, 8.0, 10.0, 12.0),
    "turn_weight": (0.5, 1.0, 2.0),
}


def _search_score(r: dict) -> float:
    return r["success"] - 2.0 * r["collision"] + 0.2 * r["mean_speed"] / V_MAX


def stage_search(n: int, base: dict, trials: int, rng: random.Random) -> list[tuple[float, dict]]:
    """Random search over the avoidance gains on OPE layouts; returns (score, gains) sorted."""
    scored = []
    candidates = [dict(base)]
    for _ in range(trials):
        candidates.append({**base, **{k: rng.choice(v) for k, v in SEARCH_SPACE.items()}})
    for gains in candidates:
        r = evaluate(gains, "ope", n, TUNING_SEEDS["search"])
        score = _search_score(r)
        print(f"search {gains}: score {score:.4f} {_public(r)}", flush=True)
        scored.append((score, gains))
    scored.sort(key=lambda t: -t[0])
    return scored


# --------------------------------------------------------------------------------------------
# failure analysis: is a layout solvable at all?
# --------------------------------------------------------------------------------------------
def shortest_path_lengths(
    layout: Layout, robot: RobotParams | None = None, resolution: float = 1.0, extent: float = 130
) -> torch.Tensor:
    """Grid geodesic length (m) start -> goal for a disc robot of radius R_eff; inf if cut off.

    Free cells are those whose centre is more than R_eff from every obstacle surface (the env's
    collision rule); distances propagate with 8-neighbour steps (error below ~8 %).
    """
    robot = robot or RobotParams()
    n = layout.batch_size[0]
    ticks = torch.arange(-extent, extent + 1e-6, resolution)
    gx, gy = torch.meshgrid(ticks, ticks, indexing="xy")
    pts = torch.stack((gx, gy), dim=-1).view(1, -1, 1, 2)
    obs = layout.obstacles.cpu().view(n, 1, -1, 3)
    surf = (pts - obs[..., :2]).norm(dim=-1) - obs[..., 2]
    surf = torch.where(layout.obstacle_mask.cpu().view(n, 1, -1), surf, math.inf)
    free = (surf.min(dim=-1).values > robot.effective_radius).view(n, *gx.shape)
    size = ticks.numel()

    def cell(p: torch.Tensor) -> torch.Tensor:
        return ((p + extent) / resolution).round().long().clamp(0, size - 1)

    dist = torch.full((n, size, size), math.inf)
    s = cell(layout.start[:, :2].cpu())
    rows = torch.arange(n)
    dist[rows, s[:, 1], s[:, 0]] = 0.0
    steps = [(dy, dx, resolution * math.hypot(dx, dy)) for dy in (-1, 0, 1) for dx in (-1, 0, 1)]
    steps = [t for t in steps if t[2] > 0]
    pad = torch.full((n, size + 2, size + 2), math.inf)
    for _ in range(4 * size):
        pad[:, 1:-1, 1:-1] = dist
        new = dist
        for dy, dx, w in steps:
            shifted = pad[:, 1 + dy : 1 + dy + size, 1 + dx : 1 + dx + size] + w
            new = torch.minimum(new, shifted)
        new = torch.where(free, new, math.inf)
        new[rows, s[:, 1], s[:, 0]] = 0.0
        if torch.equal(new, dist):
            break
        dist = new
    g = cell(layout.goal.cpu())
    return dist[rows, g[:, 1], g[:, 0]]


def analyse_failures(r: dict, out_dir: Path | None) -> dict:
    """Classify failures: unsolvable (cut off / path longer than the budget) vs controller."""
    res, layout = r["_result"], r["_layout"]
    failed = ~res["goal"]
    info = {"failed": int(failed.sum())}
    if not bool(failed.any()):
        return info
    sub = layout[failed]
    length = shortest_path_lengths(sub)
    budget = sub.max_steps.float() * 0.5 * V_MAX
    straight = (sub.goal - sub.start[:, :2]).norm(dim=-1)
    kinds = []
    for i in range(sub.batch_size[0]):
        if not math.isfinite(length[i]):
            kinds.append("cut_off")
        elif length[i] > budget[i]:
            kinds.append("too_long")
        else:
            kinds.append("solvable")
    info["kinds"] = {k: kinds.count(k) for k in set(kinds)}
    info["rows"] = [
        {
            "row": int(i),
            "event": "collision" if bool(res["collision"][i]) else "timeout",
            "geodesic_m": float(length[j]),
            "straight_m": float(straight[j]),
            "kind": kinds[j],
        }
        for j, i in enumerate(failed.nonzero().flatten().tolist())
    ]
    if out_dir is not None:
        path = out_dir / f"failures_{r['scenario']}_seed{r['seed']}.pt"
        save_failures(
            layout,
            failed,
            path,
            collision=res["collision"],
            timeout=res["timeout"],
            xy=res["xy"],
        )
        info["saved"] = str(path)
    return info


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--stage", choices=("pd", "search", "validate", "all"), default="all")
    p.add_argument("--n", type=int, default=256, help="layouts per evaluation")
    p.add_argument("--trials", type=int, default=12, help="random-search trials (stage B)")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--rng", type=int, default=1999, help="seed of the random search itself")
    p.add_argument("--gains", type=str, default="{}", help="JSON base gains")
    p.add_argument("--failures", type=Path, default=None, help="directory for failure layouts")
    p.add_argument("--out", type=Path, default=None, help="write a JSON summary here")
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    base = ClassicalGains.from_mapping(json.loads(args.gains)).to_dict()
    base.pop("offsets_deg")
    summary: dict = {"seeds": TUNING_SEEDS}
    if args.stage in ("pd", "all"):
        base = stage_pd(min(args.n, 128), base)
        summary["pd"] = base
    top = [(0.0, base)]
    if args.stage in ("search", "all"):
        top = stage_search(args.n, base, args.trials, random.Random(args.rng))[:3]
        summary["search_top"] = top
    if args.stage in ("validate", "all"):
        val = []
        for _, gains in top:
            rows = {}
            for key in ("val_dte", "val_ope"):
                r = evaluate(gains, key[4:], args.n, TUNING_SEEDS[key])
                rows[key] = _public(r)
                rows[key + "_failures"] = analyse_failures(r, args.failures)
            print(f"validate {gains}: {json.dumps(rows, indent=1)}", flush=True)
            val.append({"gains": gains, **rows})
        summary["validation"] = val
    if args.out is not None:
        args.out.write_text(json.dumps(summary, indent=1))


if __name__ == "__main__":
    main()

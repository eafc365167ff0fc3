"""Tune the classical baseline (``deepsea_rl.baselines.classical``) on TRAINING scenarios only.

Procedure (documented in ``docs/classical_baseline.md``):

* Stage A (heading PD law): grid over ``heading_kp`` x ``heading_kd`` on obstacle-free ``free``
  layouts (``sample_layouts("free", n, Generator(seed=1000))``), score = mean efficiency
  ``straight distance / (episode time * 0.84 m/s)`` minus 2 x the failure rate.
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
    shortest_path_lengths,
)
from deepsea_rl.config import EnvConfig
from deepsea_rl.env import MiningEnv
from deepsea_rl.scenarios import sample_layouts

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
    straight = seg.norm(dim=-1)
    efficiency = straight / (res["steps"].float() * env.config.robot.control_dt * V_MAX)
    return {
        "scenario": scenario,
        "seed": seed,
        "n": n,
        "success": res["goal"].float().mean().item(),
        "collision": res["collision"].float().mean().item(),
        "timeout": res["timeout"].float().mean().item(),
        "mean_speed": res["mean_speed"].mean().item(),
        "cross_track": xtrack.mean().item(),
        "efficiency": torch.where(res["goal"], efficiency, 0.0).mean().item(),
        "seconds": time.time() - t0,
        "_result": res,
        "_layout": layout,
    }


def _public(r: dict) -> dict:
    return {k: v for k, v in r.items() if not k.startswith("_")}


def stage_pd(n: int, base: dict) -> dict:
    """Grid over the heading PD gains on obstacle-free layouts."""
    best, best_score = None, -math.inf
    for kp, kd in itertools.product((3.0, 4.5, 6.0, 8.0), (0.0, 4.0)):
        gains = {**base, "heading_kp": kp, "heading_kd": kd}
        r = evaluate(gains, "free", n, TUNING_SEEDS["pd"])
        score = r["efficiency"] - 2.0 * (1.0 - r["success"])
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
    "hysteresis_weight": (0.0, 1.5, 3.0, 5.0),
    "side_bias": (0.0, 1.0, 2.0),
}


REFINE_SPACE = {
    "safety_margin": (3.0, 4.0, 5.0, 6.0),
    "horizon_s": (10.0, 12.0, 16.0),
    "clearance_weight": (1.0, 2.0, 4.0),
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


def stage_refine(n: int, base: dict) -> list[tuple[float, dict]]:
    """One-at-a-time coordinate search around ``base`` (REFINE_SPACE, incl. values beyond the
    random-search grid) on the same OPE layouts; keeps a change only if the score improves."""
    best = dict(base)
    best_score = _search_score(evaluate(best, "ope", n, TUNING_SEEDS["search"]))
    print(f"refine start {best_score:.4f}", flush=True)
    tried = [(best_score, dict(best))]
    for key, values in REFINE_SPACE.items():
        for value in values:
            if value == best[key]:
                continue
            gains = {**best, key: value}
            r = evaluate(gains, "ope", n, TUNING_SEEDS["search"])
            score = _search_score(r)
            print(f"refine {key}={value}: score {score:.4f} {_public(r)}", flush=True)
            tried.append((score, gains))
            if score > best_score:
                best, best_score = gains, score
    tried.sort(key=lambda t: -t[0])
    return tried


# --------------------------------------------------------------------------------------------
# failure analysis: is a layout solvable at all?
# --------------------------------------------------------------------------------------------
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
    p.add_argument("--stage", choices=("pd", "search", "refine", "validate", "all"), default="all")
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
    if args.stage in ("refine", "all"):
        refined = stage_refine(args.n, top[0][1])
        summary["refine_top"] = refined[:3]
        top = [refined[0]] + [t for t in top if t[1] != refined[0][1]][:1]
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

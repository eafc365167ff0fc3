"""The online actor against the TD3 target actor of the same training checkpoint.

    python docs/experiments/target_vs_online.py <run dir or final.pt> [...] [--csv out.csv]

Both actors come from the checkpoint's training state (``training.loss``:
``actor_network_params`` and ``target_actor_network_params``), whichever of them the file's
top-level ``actor`` holds (``train.deploy_actor``). Each runs the straight, ``s_path`` and
obstacles protocols (seed 0, 500 trials, SPEC §6 settings, as ``evaluate.py``); printed and
optionally written as CSV rows (run, actor, protocol, completion, collision, deviation m,
speed m/s).
"""

from __future__ import annotations

import argparse
import csv
import tempfile
from pathlib import Path

import torch

from deepsea_rl.checkpoint import load_checkpoint, save_checkpoint
from deepsea_rl.evaluation import EvalSettings, run_protocol
from deepsea_rl.policies import load_policy

PROTOCOLS = ("straight", "s_path", "obstacles")


def actor_states(path: Path) -> dict[str, dict]:
    """``{"online": data, "target": data}``: the checkpoint with each actor as its ``actor``."""
    data = load_checkpoint(path)
    loss = data["training"]["loss"]
    out = {}
    for name, prefix in (
        ("online", "actor_network_params."),
        ("target", "target_actor_network_params."),
    ):
        actor = {k[len(prefix) :]: v for k, v in loss.items() if k.startswith(prefix)}
        if set(actor) != set(data["actor"]):
            raise SystemExit(f"{path}: {name} actor keys do not match the checkpoint's actor")
        out[name] = {k: v for k, v in data.items() if k != "training"} | {"actor": actor}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+")
    ap.add_argument("--csv", default=None)
    ap.add_argument("--trials", type=int, default=500)
    args = ap.parse_args()
    torch.set_num_threads(1)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for run in args.runs:
            path = Path(run)
            if path.is_dir():
                path = path / "checkpoints" / "final.pt"
            for name, data in actor_states(path).items():
                file = Path(tmp) / f"{name}.pt"
                save_checkpoint(data, file)
                policy = load_policy(str(file))
                for proto in PROTOCOLS:
                    s = run_protocol(
                        proto, policy, EvalSettings(trials=args.trials, seed=0)
                    ).summary
                    row = {
                        "run": run,
                        "actor": name,
                        "protocol": proto,
                        "completion": round(s["completion_rate"], 4),
                        "collision": round(s["collision_rate"], 4),
                        "deviation_m": round(s["deviation"], 4) if "deviation" in s else "",
                        "speed_mps": round(s["average_speed"], 4),
                    }
                    rows.append(row)
                    print(",".join(str(v) for v in row.values()), flush=True)
    if args.csv:
        with open(args.csv, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(rows[0]))
            w.writeheader()
            w.writerows(rows)


if __name__ == "__main__":
    main()

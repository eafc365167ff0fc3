"""How much a better checkpoint selection could give: every validation snapshot on the test set.

    python docs/experiments/snapshot_oracle.py <run dir> [<run dir> ...] --out DIR \
        [--actors online] [--deploy-throttle balanced]

Each run must have been trained with ``train.validation_snapshots=true``. The script runs
``evaluate.py`` (seed 0, 500 trials, every protocol; deployed as saved) on **every** snapshot
``checkpoints/validation/<frames>_<actor>.pt`` of the given actors (cached per snapshot, as in
``selection_study.py``), and writes ``<out>/oracle.csv``: one row per snapshot with its
validation row from the run's ``validation.csv`` (the deployed actor's, so only for the actor
``train.deploy_actor`` names), its nine test rows and the targets it meets (``seeds_table.ROWS``),
and whether it is the run's ``best.pt`` (same frames). ``--deploy-throttle`` re-deploys every
snapshot with that ``train.deploy_throttle`` (as ``selection_study.py``); a snapshot saved with
another one then gets no validation columns (the stored rows are of its saved deployment).

This uses the **test** set to rank snapshots, so it is a diagnostic, not a selection rule: the
best snapshot of a run is an upper bound on what any rule choosing among these snapshots can
reach, and the gap to ``best.pt`` says whether the misses are the selection's or the training's.
It prints per run: ``best.pt``'s targets, the best snapshot's targets and frames, and how many
snapshots meet all nine; then per target row, how many snapshots (and ``best.pt``) meet it.
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

import torch
from omegaconf import OmegaConf
from tqdm import tqdm

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from seeds_table import ROWS, targets_met, value  # noqa: E402
from selection_study import SNAPSHOT, evaluate  # noqa: E402

VALIDATION_KEYS = (
    "score",
    "roe/success",
    "roe/collision",
    "roe/timeout",
    "ope/success",
    "ope/collision",
    "ope/timeout",
    "straight/speed",
    "straight/deviation",
    "s_path/speed",
    "s_path/deviation",
)


def snapshots(run: Path, actors: tuple[str, ...]) -> list[tuple[int, str]]:
    """(frames, actor) of every validation snapshot of ``run`` with an actor in ``actors``."""
    folder = run / "checkpoints" / "validation"
    if not folder.is_dir():
        raise SystemExit(
            f"{run}: no checkpoints/validation/ (train with train.validation_snapshots=true)"
        )
    found = []
    for f in sorted(folder.iterdir()):
        m = SNAPSHOT.fullmatch(f.name)
        if m and m.group(2) in actors:
            found.append((int(m.group(1)), m.group(2)))
    if not found:
        raise SystemExit(f"{run}: no snapshots of actors {actors} in {folder}")
    return found


def validation_rows(run: Path) -> dict[int, dict[str, float]]:
    """The run's ``validation.csv`` rows (the deployed actor's), by frames."""
    with open(run / "validation.csv") as fh:
        return {int(r["frames"]): {k: float(v) for k, v in r.items()} for r in csv.DictReader(fh)}


def saved_throttle(run: Path, frames: int, actor: str) -> object:
    """The ``train.deploy_throttle`` a snapshot was saved with (its ``actor_spec``)."""
    path = run / "checkpoints" / "validation" / f"{frames:010d}_{actor}.pt"
    ck = torch.load(path, map_location="cpu", weights_only=False)
    return ck["actor_spec"].get("throttle", False)


def deployed_actor(run: Path) -> str:
    """The actor (online / target) whose rows the run's ``validation.csv`` holds."""
    cfg = OmegaConf.load(run / "resolved_config.yaml")
    return str(OmegaConf.select(cfg, "train.deploy_actor", default="online"))


def best_frames(run: Path) -> int | None:
    """Frames of the run's ``best.pt`` (None without one)."""
    path = run / "checkpoints" / "best.pt"
    if not path.exists():
        return None
    ck = torch.load(path, map_location="cpu", weights_only=False)
    return int(ck["frames"])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("runs", nargs="+", type=Path)
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--actors", nargs="+", default=["online"], choices=["online", "target"])
    parser.add_argument("--trials", type=int, default=500)
    parser.add_argument(
        "--deploy-throttle",
        choices=["false", "true", "balanced"],
        help="re-deploy every snapshot with this train.deploy_throttle (default: as saved)",
    )
    args = parser.parse_args()
    deploy = None if args.deploy_throttle is None else [f"deploy_throttle={args.deploy_throttle}"]
    wanted = {"false": False, "true": True, "balanced": "balanced"}.get(args.deploy_throttle)
    jobs = [(run, f, a) for run in args.runs for f, a in snapshots(run, tuple(args.actors))]
    rows_of = {run: validation_rows(run) for run in args.runs}
    best_of = {run: best_frames(run) for run in args.runs}
    deployed_of = {run: deployed_actor(run) for run in args.runs}
    table = []
    for run, frames, actor in tqdm(jobs, desc="snapshots", unit="eval"):
        metrics = evaluate(run, frames, actor, args.out, args.trials, deploy)
        row = {"run": run.name, "frames": frames, "actor": actor}
        as_saved = deploy is None or saved_throttle(run, frames, actor) == wanted
        vrow = rows_of[run].get(frames) if actor == deployed_of[run] and as_saved else None
        for k in VALIDATION_KEYS:
            row[f"val/{k}"] = "" if vrow is None else vrow[k]
        for label, proto, key, _, _ in ROWS:
            row[label] = value(metrics, proto, key)
        row["targets"] = targets_met(metrics)
        row["best_pt"] = frames == best_of[run] and actor == deployed_of[run]
        table.append(row)
    args.out.mkdir(parents=True, exist_ok=True)
    with open(args.out / "oracle.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(table[0]))
        writer.writeheader()
        writer.writerows(table)
    print("| run | best.pt (k frames): targets | best snapshot (k frames): targets | "
          "snapshots meeting all 9 |")  # fmt: skip
    print("|---|---|---|---|")
    for run in args.runs:
        rows = [r for r in table if r["run"] == run.name]
        best = [r for r in rows if r["best_pt"]]
        top = max(r["targets"] for r in rows)
        at_top = ", ".join(f"{r['frames'] // 1000}" for r in rows if r["targets"] == top)
        picked = f"{best[0]['frames'] // 1000}: {best[0]['targets']}" if best else "-"
        nine = sum(r["targets"] == len(ROWS) for r in rows)
        print(f"| {run.name} | {picked} | {at_top}: {top} | {nine} of {len(rows)} |")
    print("\n| row (target) | snapshots meeting it | best.pt meeting it |\n|---|---|---|")
    for label, _, _, _, (op, target) in ROWS:
        met = [r[label] >= target if op == ">=" else r[label] <= target for r in table]
        best = [m for m, r in zip(met, table, strict=True) if r["best_pt"]]
        counts = f"{sum(met)} of {len(met)} | {sum(best)} of {len(best)}"
        print(f"| {label} ({op} {target}) | {counts} |")


if __name__ == "__main__":
    main()

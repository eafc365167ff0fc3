"""Which saved actor to deploy: checkpoint-selection rules compared on the test protocols.

    python docs/experiments/selection_study.py <run dir> [<run dir> ...] [--out DIR]

Each run must have been trained with ``train.validation_snapshots=true``, so that
``checkpoints/validation/<frames>_{online,target}.pt`` hold both actors of every validation.
For each run the script

1. validates every snapshot on the run's own validation set (``train.validation`` of its
   ``resolved_config.yaml``); a snapshot that already carries its row (the deployed actor's,
   written during training) is re-validated too, and the two must agree;
2. lets each rule of :data:`RULES` pick one snapshot from **validation rows only**, from each
   pool: the online snapshots, the target snapshots, and either;
3. runs ``evaluate.py`` (seed 0, 500 trials, every protocol) once per picked snapshot, into
   ``<out>/<run name>/<frames>_<actor>/``.

It writes ``<out>/validation_rows.csv`` (every snapshot's validation metrics; also per run in
``<out>/<run name>/``, which a rerun reuses) and ``<out>/selection.csv`` (run, pool, rule,
actor, frames, validation score, test rows, targets met),
and prints the latter. The targets are those of ``seeds_table.ROWS``.
"""

from __future__ import annotations

import argparse
import csv
import json
import re
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import torch
from omegaconf import OmegaConf

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from seeds_table import ROWS, value  # noqa: E402

from deepsea_rl.checkpoint import load_actor, load_checkpoint  # noqa: E402
from deepsea_rl.training import _env_config  # noqa: E402
from deepsea_rl.validation import build_validation_set, run_validation  # noqa: E402

ROOT = HERE.parents[1]
SNAPSHOT = re.compile(r"(\d{10})_(online|target)\.pt")


def _deviation(row: dict[str, float]) -> float:
    return 0.5 * (row["straight/deviation"] + row["s_path/deviation"])


def _at_100k(row: dict) -> bool:
    """A validation at a multiple of 100 k frames (the default cadence), e.g. 100 352."""
    return round(row["frames"] / 50_000) % 2 == 0


#: rule name -> (description, key of a validation row to maximise over the candidate rows,
#: filter of candidate rows). Ties keep the earlier snapshot, as best.pt does.
RULES: dict[str, tuple[str, Callable[[dict], float], Callable[[dict], bool]]] = {
    "score_100k": (
        "the best.pt score at the default 100 k cadence (every second validation)",
        lambda r: r["score"],
        _at_100k,
    ),
    "score": ("the best.pt score at every validation", lambda r: r["score"], lambda r: True),
    "score_dev": (
        "best.pt score minus 0.1 x mean path deviation (m)",
        lambda r: r["score"] - 0.1 * _deviation(r),
        lambda r: True,
    ),
    "score_dev_100k": (
        "best.pt score minus 0.1 x mean path deviation (m), at the 100 k cadence",
        lambda r: r["score"] - 0.1 * _deviation(r),
        _at_100k,
    ),
    "near_best_dev": (
        "least mean path deviation among snapshots within 0.01 of the best score",
        lambda r: -_deviation(r),
        lambda r: r["score"] >= r["best_score"] - 0.01,
    ),
    "score_late": (
        "the best.pt score, snapshots from 400 k frames on",
        lambda r: r["score"],
        lambda r: r["frames"] >= 400_000,
    ),
    "final": ("the last snapshot", lambda r: r["frames"], lambda r: True),
}


def validate_run(
    run: Path,
    cache: Path,
    overrides: dict[str, int] | None = None,
    actors=("online", "target"),
    only_100k: bool = False,
    mirror: bool | str | None = None,
    throttle: bool | str | None = None,
) -> list[dict]:
    """Validation rows of every snapshot of ``run`` (``actors``), in frame order; cached in
    ``cache`` (a CSV that a rerun reads instead of validating again). ``mirror`` / ``throttle``:
    each snapshot re-deployed with that ``deploy_mirror`` / ``deploy_throttle`` (``None``: as
    saved).

    The set is the run's ``train.validation`` with ``overrides`` (e.g. ``{"roe": 384}``) and
    with ``deviation_weight`` 0, so ``score`` is the base score the rules build on. Stored rows
    are checked against the recomputed ones when the set is the run's own.
    """
    if cache.exists():
        rows = list(csv.DictReader(cache.open()))
        num = ("frames", "index")
        return [{k: (int(v) if k in num else v if k in ("run", "actor") else float(v))
                 for k, v in r.items()} for r in rows]  # fmt: skip
    cfg = OmegaConf.load(run / "resolved_config.yaml")
    settings = dict(OmegaConf.to_container(cfg.train.validation, resolve=True))
    own = not overrides and not settings.get("deviation_weight", 0.0)
    settings |= (overrides or {}) | {"deviation_weight": 0.0}
    vset = build_validation_set(settings, _env_config(cfg))
    files = sorted((run / "checkpoints" / "validation").glob("*.pt"))
    if not files:
        raise SystemExit(f"{run}: no checkpoints/validation/*.pt (train.validation_snapshots=true)")
    rows = []
    for i, frames in enumerate(sorted({int(SNAPSHOT.fullmatch(f.name)[1]) for f in files})):
        if only_100k and not _at_100k({"frames": frames}):
            continue
        for actor in actors:
            file = run / "checkpoints" / "validation" / f"{frames:010d}_{actor}.pt"
            actor_ = load_actor(file, deploy_mirror=mirror, deploy_throttle=throttle)
            m = run_validation(actor_, vset)
            as_saved = mirror is None and throttle is None
            stored = load_checkpoint(file).get("validation") if own and as_saved else None
            if stored is not None and abs(stored["score"] - m["score"]) > 1e-5:
                raise SystemExit(f"{file}: stored score {stored['score']} != {m['score']}")
            rows.append({"run": run.name, "actor": actor, "frames": frames, "index": i, **m})
            print(f"{run.name} {actor:6s} {frames:8d} score {m['score']:.4f}", flush=True)
    with cache.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    return rows


def pick(rows: list[dict], pools=("online", "target", "either")) -> list[dict]:
    """One row per (pool, rule): the snapshot the rule picks from validation rows only."""
    out = []
    for actor in pools:
        mine = [r for r in rows if actor in ("either", r["actor"])]
        top = max(r["score"] for r in mine)
        mine = [{**r, "best_score": top} for r in mine]
        for rule, (_, key, keep) in RULES.items():
            cands = [r for r in mine if keep(r)]
            best = max(cands, key=lambda r: (key(r), -r["frames"], r["actor"] == "target"))
            out.append({"rule": rule, "pool": actor, **best})
    return out


def evaluate(
    run: Path, frames: int, actor: str, out: Path, trials: int, deploy: list[str] | None = None
) -> dict:
    """``evaluate.py`` on one snapshot (cached: an existing ``metrics.json`` is reused);
    ``deploy``: its overrides, e.g. ``["deploy_throttle=true"]``."""
    dest = out / run.name / f"{frames:010d}_{actor}"
    if not (dest / "metrics.json").exists():
        ck = run / "checkpoints" / "validation" / f"{frames:010d}_{actor}.pt"
        cmd = [
            sys.executable, str(ROOT / "evaluate.py"), f"checkpoint={ck}", f"trials={trials}",
            "seed=0", "progress=false", f"hydra.run.dir={dest}",
        ] + list(deploy or [])  # fmt: skip
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, cwd=ROOT)
    return json.loads((dest / "metrics.json").read_text())


def print_summary(table: list[dict]) -> None:
    """Markdown: per (pool, rule), each test row as per-run values and the targets met."""
    labels = [label for label, *_ in ROWS]
    print("| pool | rule | " + " | ".join(labels) + " | targets met |")
    print("|---" * (len(labels) + 3) + "|")
    for pool in dict.fromkeys(r["pool"] for r in table):
        for rule in RULES:
            rows = [r for r in table if r["pool"] == pool and r["rule"] == rule]
            cells = []
            for label, _, _, kind, _ in ROWS:
                vals = [r[label] for r in rows]
                cells.append(" / ".join(f"{100 * v:.1f}" if kind == "pct" else f"{v:.3f}"
                                        for v in vals))  # fmt: skip
            met = " / ".join(r["targets_met"].split("/")[0] for r in rows)
            print(f"| {pool} | {rule} | " + " | ".join(cells) + f" | {met} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", type=Path)
    ap.add_argument("--out", type=Path, default=Path("selection_study"))
    ap.add_argument("--trials", type=int, default=500)
    ap.add_argument(
        "--validation",
        nargs="*",
        default=[],
        metavar="GROUP=N",
        help="validation-set sizes instead of the run's (e.g. roe=384 ope=384)",
    )
    ap.add_argument("--online-only", action="store_true", help="only the online snapshots")
    ap.add_argument(
        "--rules",
        nargs="*",
        choices=list(RULES),
        default=list(RULES),
        help="evaluate only these rules' picks (default: every rule)",
    )
    ap.add_argument(
        "--deploy-mirror",
        choices=["false", "true", "obstacle_free"],
        default=None,
        help="validate and evaluate every snapshot re-deployed with this mirror "
        "(train.deploy_mirror; default: as saved)",
    )
    ap.add_argument(
        "--deploy-throttle",
        choices=["false", "true", "balanced"],
        default=None,
        help="validate and evaluate every snapshot with (true) or without (false) full "
        "throttle off obstacles, or the side-balanced one (balanced) "
        "(train.deploy_throttle; default: as saved)",
    )
    ap.add_argument(
        "--only-100k", action="store_true", help="only snapshots at multiples of 100 k frames"
    )
    args = ap.parse_args()
    overrides = {}
    for item in args.validation:
        key, sep, val = item.partition("=")
        if not sep or not val.isdigit():
            raise SystemExit(f"--validation takes GROUP=N items, got {item!r}")
        overrides[key] = int(val)
    mirror = {"false": False, "true": True}.get(args.deploy_mirror, args.deploy_mirror)
    throttle = {"false": False, "true": True}.get(args.deploy_throttle, args.deploy_throttle)
    given = (("mirror", args.deploy_mirror), ("throttle", args.deploy_throttle))
    deploy = [f"deploy_{k}={v}" for k, v in given if v is not None]
    actors = ("online",) if args.online_only else ("online", "target")
    pools = ("online",) if args.online_only else ("online", "target", "either")
    torch.set_num_threads(1)
    args.out.mkdir(parents=True, exist_ok=True)
    all_rows, table = [], []
    for run in args.runs:
        (args.out / run.name).mkdir(parents=True, exist_ok=True)
        rows = validate_run(
            run,
            args.out / run.name / "validation_rows.csv",
            overrides,
            actors,
            args.only_100k,
            mirror,
            throttle,
        )
        all_rows += rows
        for r in pick(rows, pools):
            if r["rule"] not in args.rules:
                continue
            m = evaluate(run, r["frames"], r["actor"], args.out, args.trials, deploy)
            res = {"run": run.name, "pool": r["pool"], "rule": r["rule"], "actor": r["actor"]}
            res |= {"frames": r["frames"], "val_score": round(r["score"], 4)}
            met = 0
            for label, proto, key, _, (op, target) in ROWS:
                v = value(m, proto, key)
                res[label] = round(v, 4)
                met += v >= target if op == ">=" else v <= target
            res["targets_met"] = f"{met}/{len(ROWS)}"
            table.append(res)
            print(",".join(str(v) for v in res.values()), flush=True)
    print_summary(table)
    for name, data in (("validation_rows.csv", all_rows), ("selection.csv", table)):
        if not data:  # e.g. --rules with no rule: validation rows only
            continue
        with (args.out / name).open("w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(data[0]))
            w.writeheader()
            w.writerows(data)


if __name__ == "__main__":
    main()

"""Summarise training probes: validation curves per setting over seeds -> CSV, Markdown, figure.

    python docs/experiments/summarise.py /work/probes --out docs/experiments

Every sub-directory ``<setting>_s<seed>`` of the probe root is one training run with a
``validation.csv`` (written by ``train.py`` when ``train.validate_every_frames`` is set) and a
``resolved_config.yaml``. Runs are grouped by ``<setting>``; at each validation point the mean,
min and max over seeds are taken. Writes ``probes.csv`` (every row of every run, with setting and
seed), ``probes.md`` (a table at the last frame count all seeds of a setting reached) and
``probes.png`` (mean curves with min-max bands). With ``--paired default`` it also writes
``paired.md``: every other setting minus the ``default`` run of the same seed, per seed, at
each ``--frames`` point (a difference of the same sign on every seed is the only kind read as
real at 3 seeds).
"""

from __future__ import annotations

import argparse
import csv
import re
from collections import defaultdict
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

RUN = re.compile(r"^(?P<setting>.+)_s(?P<seed>\d+)$")
COLUMNS = (
    "roe/success",
    "ope/success",
    "ope/collision",
    "straight/speed",
    "straight/deviation",
    "s_path/success",
    "s_path/speed",
    "s_path/deviation",
    "score",
)


def read_runs(root: Path) -> dict[str, dict[int, list[dict[str, float]]]]:
    """``{setting: {seed: [validation rows]}}`` of every finished-or-running probe under root."""
    runs: dict[str, dict[int, list[dict[str, float]]]] = defaultdict(dict)
    for d in sorted(p for p in root.iterdir() if p.is_dir()):
        m = RUN.match(d.name)
        f = d / "validation.csv"
        if not m or not f.is_file():
            continue
        with f.open() as fh:
            rows = [{k: float(v) for k, v in r.items()} for r in csv.DictReader(fh)]
        if rows:
            runs[m["setting"]][int(m["seed"])] = rows
    return runs


def at_frames(rows: list[dict[str, float]], frames: float) -> dict[str, float] | None:
    """The validation row closest to ``frames`` (within 10 %), else None."""
    best = min(rows, key=lambda r: abs(r["frames"] - frames))
    return best if abs(best["frames"] - frames) <= 0.1 * frames else None


PAIRED_COLUMNS = ("ope/success", "ope/collision", "straight/speed", "s_path/deviation", "score")


def paired_table(
    runs: dict[str, dict[int, list[dict[str, float]]]],
    base: str,
    frames: list[float] | None,
) -> list[str]:
    """Markdown rows: setting minus ``base`` of the same seed ("a / b / c" over shared seeds)."""
    lines = [
        "| setting | frames | seeds | " + " | ".join(PAIRED_COLUMNS) + " |",
        "|---" * (len(PAIRED_COLUMNS) + 3) + "|",
    ]
    for setting, seeds in runs.items():
        if setting == base:
            continue
        shared = [s for s in seeds if s in runs[base]]
        if not shared:
            continue
        points = frames or [min(seeds[s][-1]["frames"] for s in shared)]
        for f in points:
            pairs = [(s, at_frames(seeds[s], f), at_frames(runs[base][s], f)) for s in shared]
            pairs = [(s, a, b) for s, a, b in pairs if a and b]
            if not pairs:
                continue
            cells = [" / ".join(f"{a[c] - b[c]:+.2f}" for _, a, b in pairs) for c in PAIRED_COLUMNS]
            seeds_txt = " / ".join(str(s) for s, _, _ in pairs)
            row = [setting, f"{int(f) // 1000} k", seeds_txt, *cells]
            lines.append("| " + " | ".join(row) + " |")
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("root", type=Path)
    ap.add_argument("--out", type=Path, default=Path("docs/experiments"))
    ap.add_argument(
        "--frames", type=float, nargs="*", default=None, help="table rows at these frame counts"
    )
    ap.add_argument(
        "--paired",
        default=None,
        metavar="SETTING",
        help="also write paired.md: each setting minus this one, same seed, per --frames point",
    )
    args = ap.parse_args()
    runs = read_runs(args.root)
    if args.paired is not None and args.paired not in runs:
        raise SystemExit(f"--paired {args.paired!r}: no such setting under {args.root}")
    args.out.mkdir(parents=True, exist_ok=True)
    with (args.out / "probes.csv").open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["setting", "seed", "frames", *COLUMNS])
        for setting, seeds in runs.items():
            for seed, rows in seeds.items():
                for r in rows:
                    w.writerow([setting, seed, int(r["frames"]), *(r.get(c) for c in COLUMNS)])
    lines = [
        "| setting | seeds | frames | " + " | ".join(COLUMNS) + " |",
        # cells: mean over seeds [min, max]
        "|---" * (len(COLUMNS) + 3) + "|",
    ]
    for setting, seeds in runs.items():
        points = args.frames or [min(rows[-1]["frames"] for rows in seeds.values())]
        for frames in points:
            picked = [r for r in (at_frames(rows, frames) for rows in seeds.values()) if r]
            if not picked:
                continue
            cells = []
            for c in COLUMNS:
                v = np.array([r[c] for r in picked])
                cells.append(
                    f"{v.mean():.2f}"
                    if len(v) == 1
                    else f"{v.mean():.2f} [{v.min():.2f}, {v.max():.2f}]"
                )
            lines.append(
                f"| {setting} | {len(picked)} | {int(frames) // 1000} k | "
                + " | ".join(cells)
                + " |"
            )
    (args.out / "probes.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    if args.paired is not None:
        paired = paired_table(runs, args.paired, args.frames)
        (args.out / "paired.md").write_text("\n".join(paired) + "\n")
        print("\n".join(paired))
    fig, axes = plt.subplots(1, 4, figsize=(18, 4))
    panels = ("score", "ope/success", "roe/success", "straight/speed")
    for ax, col in zip(axes, panels, strict=True):
        for setting, seeds in runs.items():
            grid = sorted({int(r["frames"]) for rows in seeds.values() for r in rows})
            stats = []
            for f in grid:
                v = [r[col] for r in (at_frames(rows, f) for rows in seeds.values()) if r]
                stats.append((f, np.mean(v), np.min(v), np.max(v)))
            x, mu, lo, hi = map(np.array, zip(*stats, strict=True))
            ax.plot(x, mu, label=f"{setting} ({len(seeds)} seeds)")
            ax.fill_between(x, lo, hi, alpha=0.2)
        ax.set_title(f"validation {col}")
        ax.set_xlabel("env frames")
        ax.xaxis.set_major_formatter(lambda x, _pos: f"{x / 1000:.0f} k")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(args.out / "probes.png", dpi=110)


if __name__ == "__main__":
    main()

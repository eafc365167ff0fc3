"""Where each committed run's best.pt came from: the best validation score, and the best from 400 k.

    python docs/experiments/best_frames.py [docs/experiments/default_runs]

Reads every ``<run>/validation.csv`` under the folder and prints the frame and score of the
highest validation score (what ``best.pt`` holds) and of the highest one at >= 400 k frames, and
their difference (0 when ``best.pt`` is from 400 k frames or later).
"""

from __future__ import annotations

import csv
import sys
from pathlib import Path


def main(root: Path) -> None:
    early = 0
    files = sorted(root.glob("*/validation.csv"))
    for f in files:
        rows = [(int(r["frames"]), float(r["score"])) for r in csv.DictReader(f.open())]
        best = max(rows, key=lambda t: t[1])
        late = max((t for t in rows if t[0] >= 400_000), key=lambda t: t[1])
        early += best[0] < 400_000
        print(
            f"{f.parent.name:24s} best.pt {best[0] // 1000:4d} k ({best[1]:.3f})  "
            f"best from 400 k: {late[0] // 1000:4d} k ({late[1]:.3f})  "
            f"margin {best[1] - late[1]:.3f}"
        )
    print(f"{early} of {len(files)} runs keep a best.pt from before 400 k frames")


if __name__ == "__main__":
    main(Path(sys.argv[1] if len(sys.argv) > 1 else "docs/experiments/default_runs"))

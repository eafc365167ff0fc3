"""Print a list of result rows as a ``|``-separated table and optionally save it as CSV."""

from __future__ import annotations

import csv
from pathlib import Path


def print_and_save(rows: list[dict], csv_path: Path | None = None) -> None:
    """Print ``rows`` (dicts with the same keys) one per line; write them to ``csv_path`` too."""
    if not rows:
        raise SystemExit("no rows to report")
    keys = list(rows[0])
    print(" | ".join(keys))
    for r in rows:
        print(" | ".join(str(r[k]) for k in keys))
    if csv_path is not None:
        with csv_path.open("w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=keys)
            w.writeheader()
            w.writerows(rows)

"""Where collisions happen: the obstacle a trial came closest to, and its nearest neighbour.

    python docs/experiments/collision_geometry.py <eval dir> [<eval dir> ...] [--protocol obstacles]

Each directory is an ``evaluate.py`` output with ``rollouts/<protocol>/`` (``save_rollouts``,
the default). For every trial it takes the obstacle the robot came closest to (for a collision:
the one it hit) and the surface gap ``g`` between that obstacle and its nearest other obstacle
(``|c_j - c_k| - r_j - r_k``, m), and classes the trial as docs/classical_baseline.md does:
``overlap`` (g < 0), ``closed`` (0 <= g < 2 R_eff: a passage the robot does not fit through),
``tight`` (2 R_eff <= g < 2 R_eff + 6 m), ``open`` (wider). It also counts how often the
*true* nearest obstacle changes while one is within the detection radius (the observation,
SPEC §2.2, shows only the nearest). Prints a Markdown table per directory and pooled: trials
and collision rate per class, and the mean switch count of collisions and of the other trials.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch
from tensordict import TensorDict

from deepsea_rl.config import EnvConfig
from deepsea_rl.evaluation import metrics as M
from deepsea_rl.evaluation.summary import TIGHT_GAP_MARGIN

CLASSES = ("overlap", "closed", "tight", "open")


def trial_geometry(rollout: TensorDict, r_eff: float, detection: float) -> dict[str, torch.Tensor]:
    """Per trial: gap class index (into CLASSES), collision flag, nearest-obstacle switches.

    The gap is :func:`deepsea_rl.evaluation.metrics.neighbour_gap` (what ``evaluate.py`` now
    writes as ``neighbour_gap`` and summarises as ``collision_by_spacing``), the classes those
    of :func:`deepsea_rl.evaluation.summary.spacing_summary`.
    """
    obstacles = rollout["layout", "obstacles"]  # [N, K, 3]
    mask = rollout["layout", "obstacle_mask"].bool()
    pose = rollout["steps", "pose"][..., :2]  # [N, T, 2]
    valid = rollout["steps", "valid"].bool()
    collision = rollout["trial", "collision"].bool()
    gap = M.neighbour_gap(M.clearance_per_obstacle(pose, obstacles, mask, valid), obstacles, mask)
    width = 2 * r_eff
    cls = torch.full_like(gap, CLASSES.index("open"), dtype=torch.long)
    cls = torch.where(gap < width + TIGHT_GAP_MARGIN, CLASSES.index("tight"), cls)
    cls = torch.where(gap < width, CLASSES.index("closed"), cls)
    cls = torch.where(gap < 0, CLASSES.index("overlap"), cls)
    # true nearest obstacle at each step, and whether one is within the detection radius
    surface = (pose[:, :, None] - obstacles[:, None, :, :2]).norm(dim=-1) - obstacles[:, None, :, 2]
    surface = torch.where(mask[:, None], surface, float("inf"))  # [N, T, K]
    nearest = surface.argmin(-1)
    seen = (surface.amin(-1) < detection) & valid
    changed = (nearest[:, 1:] != nearest[:, :-1]) & seen[:, 1:] & valid[:, :-1]
    return {"class": cls, "collision": collision, "switches": changed.sum(-1)}


def table(rows: dict[str, torch.Tensor]) -> str:
    """Markdown rows: per class trials / share of trials / collision rate / share of collisions."""
    cls, col = rows["class"], rows["collision"]
    out = []
    for j, name in enumerate(CLASSES):
        sel = cls == j
        n = int(sel.sum())
        c = int((sel & col).sum())
        rate = f"{100 * c / n:.1f} %" if n else "-"
        share = f"{100 * c / max(int(col.sum()), 1):.0f} %"
        out.append(f"| {name} | {n} ({100 * n / len(cls):.0f} %) | {c} | {rate} | {share} |")
    sw = rows["switches"].float()
    out.append(
        f"| all | {len(cls)} | {int(col.sum())} | {100 * col.float().mean():.1f} % | "
        f"switches: collisions {sw[col].mean():.2f}, others {sw[~col].mean():.2f} |"
    )
    return "\n".join(out)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("dirs", nargs="+", type=Path)
    parser.add_argument("--protocol", default="obstacles")
    args = parser.parse_args()
    cfg = EnvConfig()
    r_eff, detection = cfg.robot.effective_radius, cfg.detection_radius
    head = "| nearest-neighbour gap | trials | collisions | collision rate | share of collisions |"
    head += "\n|---|---|---|---|---|"
    pooled: dict[str, list[torch.Tensor]] = {"class": [], "collision": [], "switches": []}
    for d in args.dirs:
        path = d / "rollouts" / args.protocol
        if not path.is_dir():
            raise SystemExit(f"{d}: no rollouts/{args.protocol}/ (evaluate.py save_rollouts=true)")
        rows = trial_geometry(TensorDict.load_memmap(path), r_eff, detection)
        for k, v in rows.items():
            pooled[k].append(v)
        print(f"\n{d}\n\n{head}\n{table(rows)}")
    if len(args.dirs) > 1:
        cat = {k: torch.cat(v) for k, v in pooled.items()}
        print(f"\npooled over {len(args.dirs)}\n\n{head}\n{table(cat)}")


if __name__ == "__main__":
    main()

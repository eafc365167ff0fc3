"""Post hoc: a deployed actor slowed down near obstacles (a diagnostic, not a feature).

    python docs/experiments/obstacle_slowdown.py <best.pt> <out.json> C:D [C:D ...]

On the rows whose observed nearest obstacle is closer than ``D`` m (``D_RO < D``, i.e.
``obs[1] = D_RO / 15 - 1 < D / 15 - 1``) the actions are scaled toward standstill,
``a' = C (a + 1) - 1``: every commanded wheel speed ``ω_max (a + 1) / 2`` (Eq. 10) times ``C``,
so the ratio between the tracks, and with it roughly the curvature, is kept. Runs the
``obstacles`` and ``multidir`` protocols (seed 0, 500 trials, one thread) for the unchanged
actor first, then for each ``C:D``, and writes their completion and collision rates.
"""

import json
import sys
import time

import torch
from tensordict.nn import TensorDictModuleBase

from deepsea_rl.evaluation.protocols import run_protocol
from deepsea_rl.evaluation.settings import EvalSettings
from deepsea_rl.policies import load_policy


class SlowNearObstacles(TensorDictModuleBase):
    def __init__(self, inner, c: float, d: float) -> None:
        super().__init__()
        self.inner, self.c, self.d = inner, c, d
        self.in_keys, self.out_keys = inner.in_keys, inner.out_keys

    def forward(self, td):
        td = self.inner(td)
        obs, a = td.get("observation"), td.get("action")
        near = obs[..., 1:2] < self.d / 15.0 - 1.0
        td.set("action", torch.where(near, self.c * (a + 1.0) - 1.0, a))
        return td


def main() -> None:
    torch.set_num_threads(1)
    ckpt, out = sys.argv[1], sys.argv[2]
    settings = [(1.0, 30.0)] + [tuple(map(float, s.split(":"))) for s in sys.argv[3:]]
    base = load_policy({"name": "checkpoint", "path": ckpt})
    res = {}
    for c, d in settings:
        pol = base if c == 1.0 else SlowNearObstacles(base, c, d)
        row = {}
        for name in ("obstacles", "multidir"):
            t = time.time()
            s = run_protocol(name, pol, EvalSettings(seed=0, trials=500)).summary
            if name == "obstacles":
                row.update(
                    obs_completion=s["completion_rate"],
                    obs_collision=s["collision_rate"],
                    obs_timeout=s.get("timeout_rate"),
                )
            else:
                coll = s.get("collision_rate")
                row.update(
                    multidir=s["completion_rate"]["average"],
                    multidir_collision=coll.get("average") if isinstance(coll, dict) else coll,
                )
            row[name + "_s"] = round(time.time() - t, 1)
        res[f"c={c},d={d}"] = row
        print(ckpt, c, d, row, flush=True)
    with open(out, "w") as f:
        json.dump(res, f, indent=1)


if __name__ == "__main__":
    main()

"""Forward speed and slip penalty of constant track commands: is the speed target reachable?

    python docs/experiments/command_speed.py

Holds each command pattern (L1, L2, R1, R2) on 256 obstacle-free envs (random resistance
and sensor noise on, seed 0) for 80 control steps and prints the mean forward speed (m/s) over
steps 30-80, the share of steps with the slip penalty r_Slip = -1 and the mean largest slip.
"""

from __future__ import annotations

import torch

from deepsea_rl.config import EnvConfig
from deepsea_rl.env import MiningEnv

PATTERNS = (
    (1.0, 1.0, 1.0, 1.0),
    (0.9, 0.9, 0.9, 0.9),
    (0.8, 0.8, 0.8, 0.8),
    (1.0, 0.8, 1.0, 0.8),
    (0.81, 0.86, 0.80, 0.99),  # the mean command of a learned actor on the straight path
)


def main(n: int = 256, steps: int = 80, skip: int = 30) -> None:
    torch.set_num_threads(1)
    print("command (L1, L2, R1, R2) | speed m/s | slip-penalty steps | mean max slip")
    for pattern in PATTERNS:
        torch.manual_seed(0)
        env = MiningEnv(EnvConfig(scenario="free", num_envs=n))
        td = env.reset()
        speed, penalty, slip = [], [], []
        for t in range(steps):
            td["action"] = torch.tensor(pattern).expand(n, 4).clone()
            nxt = env.step(td)["next"]
            if t >= skip:
                speed.append(nxt["speed"].mean())
                penalty.append((nxt["reward_terms", "r_slip"] < 0).float().mean())
                slip.append(nxt["slip"].amax(-1).mean())
            td = nxt.exclude("reward", "done", "terminated", "truncated")
        print(
            f"{pattern} | {torch.stack(speed).mean():.3f} | "
            f"{100 * torch.stack(penalty).mean():.1f} % | {torch.stack(slip).mean():.3f}"
        )


if __name__ == "__main__":
    main()

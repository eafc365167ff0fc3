"""Non-learned baselines to compare the DRL actor against (see ``docs/classical_baseline.md``)."""

from deepsea_rl.baselines.classical import (
    ClassicalGains,
    ClassicalPolicy,
    PrivilegedClassicalPolicy,
    make_classical_policy,
)

__all__ = [
    "ClassicalGains",
    "ClassicalPolicy",
    "PrivilegedClassicalPolicy",
    "make_classical_policy",
]

"""deepsea_rl: TD3 with the Dynamic Multi-Step Update for a four-tracked deep-sea mining robot.

Modules: ``config`` (typed constants), ``dynamics`` (functional physics), ``scenarios``
(layouts), ``observation`` / ``rewards`` (pure functions), ``env`` (batched TorchRL env),
``gym_env`` (Gymnasium adapter, registered as ``DeepSeaMining-v0`` on import of this package).
"""

from deepsea_rl import gym_env as _gym_env  # noqa: F401  (registers DeepSeaMining-v0; no torch)

__version__ = "0.1.0"

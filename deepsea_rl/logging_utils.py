"""Logger factory (TorchRL loggers), named phase timers and a reader for the CSV logs.

- :func:`make_logger`: ``csv`` (default), ``wandb`` (offline unless ``mode: online``),
  ``tensorboard`` or ``none`` from the ``logger`` config group, writing under the run dir;
- :func:`close_logger`: flush/close files, ``wandb.finish()`` -- call at the end of every run so
  that the jobs of a Hydra multirun never share a logger run;
- :class:`PhaseTimer`: named wall-clock timers (collect / buffer / update ...);
- :func:`read_scalars`: ``{name: (steps, values)}`` from a run's ``CSVLogger`` files.
"""

from __future__ import annotations

import os
import time
from collections import defaultdict
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from torchrl.record.loggers import Logger

__all__ = ["LOGGER_BACKENDS", "PhaseTimer", "close_logger", "make_logger", "read_scalars"]

LOGGER_BACKENDS = ("csv", "wandb", "tensorboard", "none")


def make_logger(
    logger_cfg: Mapping[str, Any] | None,
    run_dir: str | Path,
    exp_name: str,
    config: Mapping[str, Any] | None = None,
) -> Logger | None:
    """A TorchRL logger writing under ``run_dir`` (``None`` for ``backend: none``).

    ``logger_cfg`` keys: ``backend`` (one of :data:`LOGGER_BACKENDS`), ``exp_name`` (CSV /
    TensorBoard sub-folder, default ``"logs"``); wandb only: ``project``, ``entity``, ``group``,
    ``tags``, ``mode`` (``offline`` default, ``online``, ``disabled``). ``config`` (the resolved
    run config) is attached to the wandb run.
    """
    cfg = dict(logger_cfg or {})
    backend = cfg.get("backend") or "none"
    if backend not in LOGGER_BACKENDS:
        raise ValueError(f"unknown logger.backend {backend!r}; choose one of {LOGGER_BACKENDS}")
    run_dir = Path(run_dir)
    folder = cfg.get("exp_name") or "logs"
    if backend == "none":
        return None
    if backend == "csv":
        from torchrl.record.loggers import CSVLogger

        return CSVLogger(exp_name=folder, log_dir=str(run_dir))
    if backend == "tensorboard":
        try:
            import tensorboard  # noqa: F401
        except ImportError:
            raise ImportError(
                "logger=tensorboard needs the `tensorboard` package (pip install tensorboard); "
                "or use logger=csv / logger=wandb"
            ) from None
        from torchrl.record.loggers import TensorboardLogger

        return TensorboardLogger(exp_name=folder, log_dir=str(run_dir))
    from torchrl.record.loggers import WandbLogger

    mode = cfg.get("mode") or "offline"
    if mode not in ("offline", "online", "disabled"):
        raise ValueError(f"logger.mode must be offline, online or disabled, got {mode!r}")
    if os.environ.get("WANDB_MODE") == "disabled":
        mode = "disabled"
    kwargs: dict[str, Any] = {"mode": mode, "reinit": "finish_previous"}
    for key in ("entity", "group", "job_type", "notes"):
        if cfg.get(key):
            kwargs[key] = cfg[key]
    if cfg.get("tags"):
        kwargs["tags"] = list(cfg["tags"])
    if config is not None:
        kwargs["config"] = dict(config)
    return WandbLogger(
        exp_name=exp_name,
        offline=False,  # `mode` is passed to wandb.init; offline=True would set WANDB_MODE
        save_dir=str(run_dir),
        project=cfg.get("project") or "deepsea_rl",
        log_env_packages=False,
        **kwargs,
    )


def close_logger(logger: Logger | None) -> None:
    """Flush and close the logger's files; finish a wandb run (so the next job starts anew)."""
    if logger is None:
        return
    experiment = getattr(logger, "experiment", None)
    name = type(logger).__name__
    if name == "WandbLogger" and experiment is not None:
        experiment.finish()
        return
    if name == "TensorboardLogger" and experiment is not None:
        experiment.flush()
        experiment.close()
        return
    for fd in getattr(experiment, "files", {}).values():
        fd.close()
    if experiment is not None and hasattr(experiment, "files"):
        experiment.files.clear()


class PhaseTimer:
    """Named wall-clock timers: ``with timer("update"): ...``; :meth:`pop` returns and resets.

    Like ``torchrl._utils.timeit`` but an instance (no global state shared between runs).
    """

    def __init__(self) -> None:
        self._totals: dict[str, float] = defaultdict(float)
        self._start = time.perf_counter()

    @contextmanager
    def __call__(self, name: str) -> Iterator[None]:
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self._totals[name] += time.perf_counter() - t0

    def pop(self) -> tuple[dict[str, float], float]:
        """``(seconds per phase, wall seconds)`` since the last pop; resets both."""
        now = time.perf_counter()
        out, wall = dict(self._totals), now - self._start
        self._totals.clear()
        self._start = now
        return out, wall


def read_scalars(run_dir: str | Path) -> dict[str, tuple[list[int], list[float]]]:
    """All ``CSVLogger`` scalars below ``run_dir``: ``{"train/success_rate": (steps, values)}``.

    A population's run directory (``population.json``) reads its kept member's.
    """
    from deepsea_rl.population import chosen_member_dir

    run_dir = chosen_member_dir(run_dir) or Path(run_dir)
    out: dict[str, tuple[list[int], list[float]]] = {}
    for path in sorted(run_dir.rglob("scalars/**/*.csv")):
        parts = path.parts
        k = len(parts) - 1 - parts[::-1].index("scalars")
        name = "/".join(parts[k + 1 :])[: -len(".csv")]
        steps, values = [], []
        for line in path.read_text().splitlines():
            if line.strip():
                s, v = line.split(",")
                steps.append(int(float(s)))
                values.append(float(v))
        out[name] = (steps, values)
    return out

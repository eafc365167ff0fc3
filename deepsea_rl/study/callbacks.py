"""Hydra callback of a study: evaluate every training job as it ends, aggregate the sweep.

Enabled by the config group ``+study=evaluate`` (``conf/study/evaluate.yaml``), which sets
``hydra.callbacks.study`` to :class:`StudyCallback` and the options under ``study:``::

    python train.py -m +study=evaluate env=roe,ope,dte algo.nstep=1,5 seed=1,2,3 \\
        hydra/launcher=joblib hydra.launcher.n_jobs=2

- ``on_job_start`` writes ``status.json`` = ``running`` into the job directory (a job killed
  later keeps that status and no ``summary.json``: the aggregation reports it);
- ``on_job_end`` (in the job's process: a joblib worker, a submitit or Ray job) marks a failed
  or interrupted job in ``status.json`` and otherwise runs ``evaluate.py``'s protocols on its
  checkpoint (``study.evaluate.*``: trials, protocols, checkpoint, ...; default the full
  500-trial test set), writing ``eval/`` and ``metrics.json``. A failed evaluation is recorded
  (``eval_failed``) and never stops the sweep;
- ``on_multirun_end`` (the launching process) runs the aggregation over the sweep directory
  when ``study.aggregate.enabled`` (``study.md``, ``study.json`` and figures in
  ``study.aggregate.out``, default ``<sweep dir>/study``).

``train.py`` exits with ``SystemExit`` on bad input or a signal, which skips ``on_job_end``:
such jobs keep ``status.json`` = ``running`` (and an interrupted run's ``summary.json`` says
``interrupted``), so :func:`deepsea_rl.study.jobs.job_status` still classifies them.
"""

from __future__ import annotations

import json
import logging
import traceback
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from hydra.experimental.callback import Callback
from omegaconf import DictConfig, OmegaConf

from deepsea_rl.study.jobs import JobStatus, evaluate_job, write_status

log = logging.getLogger(__name__)

__all__ = ["StudyCallback"]


def _study_options(config: DictConfig, key: str) -> dict[str, Any]:
    node = OmegaConf.select(config, f"study.{key}", default=None)
    if node is None:
        return {}
    value = OmegaConf.to_container(node, resolve=True) if isinstance(node, DictConfig) else node
    return dict(value) if isinstance(value, Mapping) else {}


def _job_dir(config: DictConfig) -> Path | None:
    out = OmegaConf.select(config, "hydra.runtime.output_dir", default=None)
    return Path(str(out)) if out else None


def _read_summary(d: Path) -> Mapping[str, Any] | None:
    try:
        data = json.loads((d / "summary.json").read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, Mapping) else None


class StudyCallback(Callback):
    """Per-job evaluation and end-of-sweep aggregation (see the module docstring)."""

    def __init__(self, evaluate: bool = True, aggregate: bool = True) -> None:
        self.evaluate = evaluate
        self.aggregate = aggregate

    def on_job_start(self, config: DictConfig, **kwargs: Any) -> None:
        d = _job_dir(config)
        if d is not None:
            d.mkdir(parents=True, exist_ok=True)
            write_status(d, JobStatus.RUNNING, "training")

    def on_job_end(self, config: DictConfig, job_return: Any, **kwargs: Any) -> None:
        from hydra.core.utils import JobStatus as HydraJobStatus

        d = _job_dir(config)
        if d is None:
            return
        if job_return.status == HydraJobStatus.FAILED:
            err = job_return._return_value
            write_status(d, JobStatus.FAILED, f"{type(err).__name__}: {err}")
            log.warning("study: job %s failed (%s); not evaluated", d.name, err)
            return
        summary = job_return._return_value  # train.py's summary (a float under +study=optuna)
        if not isinstance(summary, Mapping):
            summary = _read_summary(d)
        if summary is None or not (d / "summary.json").is_file():
            write_status(d, JobStatus.FAILED, "the job wrote no summary.json")
            return
        if summary.get("interrupted"):
            write_status(d, JobStatus.INTERRUPTED, f"stopped by {summary.get('stop_reason')}")
            return
        if not self.evaluate:
            write_status(d, "completed", "trained; evaluation off")
            return
        opts = _study_options(config, "evaluate")
        write_status(d, "evaluating", f"{opts.get('trials', 500)} trials")
        try:
            metrics = evaluate_job(d, opts)
        except Exception as err:  # recorded, never stops the sweep
            write_status(
                d, "eval_failed", f"{type(err).__name__}: {err}", traceback=traceback.format_exc()
            )
            log.error("study: evaluation of %s failed: %s", d.name, err)
            return
        meta = metrics.get("meta", {})
        write_status(
            d,
            "evaluated",
            "",
            trials=meta.get("trials"),
            protocols=meta.get("protocols"),
            wall_time_s=meta.get("wall_time_s"),
        )
        log.info("study: evaluated %s in %.0f s", d.name, meta.get("wall_time_s") or 0.0)

    def on_multirun_end(self, config: DictConfig, **kwargs: Any) -> None:
        opts = _study_options(config, "aggregate")
        if not self.aggregate or not opts.get("enabled", False):
            return
        sweep_dir = OmegaConf.select(config, "hydra.sweep.dir", default=None)
        if not sweep_dir:
            return
        from deepsea_rl.study.aggregate import aggregate

        try:
            result = aggregate(
                [sweep_dir],
                out=opts.get("out") or Path(str(sweep_dir)) / "study",
                claims=opts.get("claims"),
                reps=int(opts.get("reps", 2000)),
                seed=int(opts.get("seed", 0)),
                figures=bool(opts.get("figures", True)),
            )
        except Exception as err:  # the jobs are done: report, do not fail the sweep
            log.error("study: aggregation of %s failed: %s", sweep_dir, err)
            return
        log.info("study: claims table %s", result["paths"]["md"])

"""What ``evaluate.py`` does: policy -> protocols -> ``metrics.json``, CSVs, rollouts, figures,
``report.md``, as a few named steps (:func:`run_evaluation`)."""

from __future__ import annotations

import dataclasses
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import torch
from torch import nn

from deepsea_rl.checkpoint import run_facts
from deepsea_rl.evaluation import plotting, protocols, report
from deepsea_rl.evaluation.protocols import ProtocolResult
from deepsea_rl.evaluation.settings import (
    PATH_PROTOCOLS,
    EvalSettings,
    EvaluationError,
    parse_protocols,
    settings_from_mapping,
)
from deepsea_rl.observation import observation_dim
from deepsea_rl.policies import load_policy, policy_info
from deepsea_rl.population import chosen_member_dir

__all__ = ["run_evaluation", "training_nstep"]

#: EvalSettings fields recorded under ``meta.test`` of metrics.json.
_TEST_FIELDS = (
    "position_jitter",
    "heading_jitter_deg",
    "steps_per_100m",
    "repeat_runs",
    "directions_deg",
    "max_batch",
    "env_compile",
)


def training_nstep(config: Any) -> int | None:
    """The n of the n-step update in a training config (``algo.nstep``; None if absent)."""
    return run_facts(config if isinstance(config, Mapping) else {})["nstep"]


def _guess_run_dir(policy_path: str | None) -> Path | None:
    """The training run directory above a checkpoint: one with ``.hydra`` or CSV scalar logs.

    In a population's run directory (``train.population``) it is the chosen member's.
    """
    if not policy_path:
        return None
    p = Path(policy_path).resolve()
    for parent in list(p.parents)[:3]:
        member = chosen_member_dir(parent)  # a population's curves: its chosen member's
        if member is not None and member.is_dir():
            return member
        if (
            (parent / ".hydra").is_dir()
            or any(parent.glob("*/scalars"))
            or any(parent.glob("*/*/scalars"))
        ):
            return parent
    return None


def _policy_spec(cfg: Mapping[str, Any]) -> Any:
    checkpoint = cfg.get("checkpoint")
    policy = cfg.get("policy")
    name = policy.get("name") if isinstance(policy, Mapping) else policy
    # None = the actor as its checkpoint holds it
    extra = {k: cfg[k] for k in ("deploy_mirror", "deploy_throttle") if cfg.get(k) is not None}
    if checkpoint not in (None, ""):
        if name not in (None, "checkpoint"):
            raise EvaluationError(
                f"checkpoint={checkpoint!r} given together with policy={name!r}; choose one"
            )
        return {
            **(dict(policy) if isinstance(policy, Mapping) else {}),
            "name": "checkpoint",
            "path": str(checkpoint),
            **extra,
        }
    if name in (None, "checkpoint"):
        path = policy.get("path") if isinstance(policy, Mapping) else None
        if path in (None, ""):
            raise EvaluationError(
                "no policy to evaluate: pass checkpoint=PATH, or policy=straight / policy=classical"
            )
        return {**policy, **extra} if isinstance(policy, Mapping) else policy
    for key, value in extra.items():
        raise EvaluationError(
            f"{key}={value} applies to a checkpoint's actor, not to policy={name!r}"
        )
    return policy


def _tqdm_factory(enabled: bool, names: Sequence[str]) -> Callable | None:
    if not enabled:
        return None
    from tqdm.auto import tqdm

    order = {n: i + 1 for i, n in enumerate(names)}
    bars: list[Any] = []

    def factory(name: str, n_envs: int, max_steps: int) -> Callable[[int, int], None]:
        for bar in bars:
            bar.close()
        bar = tqdm(
            total=max_steps,
            desc=f"[{order.get(name, '?')}/{len(names)}] {name}",
            unit="step",
            leave=True,
            dynamic_ncols=True,
        )
        bars.append(bar)

        def progress(step: int, n_alive: int) -> None:
            bar.set_postfix_str(f"running {n_alive}/{n_envs}", refresh=False)
            bar.update(step - bar.n)
            if n_alive == 0:
                bar.close()

        return progress

    return factory


def _check_options(cfg: Mapping[str, Any]) -> None:
    """``threads`` and the boolean switches of evaluate.yaml, named when wrong."""
    threads = cfg.get("threads")
    if threads is not None and (
        isinstance(threads, bool) or not isinstance(threads, int) or threads < 1
    ):
        raise EvaluationError(f"threads must be null or an integer >= 1, got {threads!r}")
    for key in ("save_rollouts", "figures", "progress"):
        if not isinstance(cfg.get(key, False), bool):
            raise EvaluationError(f"{key} must be true or false, got {cfg[key]!r}")


def _load(
    cfg: Mapping[str, Any], settings: EvalSettings, policy: nn.Module | None
) -> tuple[nn.Module, dict[str, Any]]:
    """The policy to evaluate (loaded from ``checkpoint`` / ``policy`` unless given) + its info."""
    if policy is None:
        policy = load_policy(_policy_spec(cfg), env_config=settings.env)
    policy = policy.to(settings.device)
    info = policy_info(policy)
    _match_observation(cfg, settings, info)
    if cfg.get("progress") and info.get("path"):  # which file a run directory resolved to
        frames = f", {info['frames']} env frames" if "frames" in info else ""
        print(f"policy: {info['path']}{frames}", file=sys.stderr)
    return policy, info


def _match_observation(
    cfg: Mapping[str, Any], settings: EvalSettings, info: Mapping[str, Any]
) -> None:
    """Set ``settings.env.observed_obstacles`` to the policy's (a trained actor's observation
    width decides it), or raise if ``env.observed_obstacles`` was given and disagrees."""
    wanted = info.get("observed_obstacles")
    if not isinstance(wanted, int) or wanted == settings.env.observed_obstacles:
        return
    given = (cfg.get("env") or {}).get("observed_obstacles")  # null in evaluate.yaml
    if given is not None:
        raise EvaluationError(
            f"env.observed_obstacles={given!r}, but the policy {info.get('path', '')!r} was "
            f"trained with {wanted} observed obstacle(s) (observation width "
            f"{observation_dim(wanted)}); leave env.observed_obstacles out to follow the policy"
        )
    settings.env = dataclasses.replace(settings.env, observed_obstacles=wanted)


def _meta(
    cfg: Mapping[str, Any],
    settings: EvalSettings,
    names: list[str],
    policy: nn.Module,
    info: dict[str, Any],
    run_dir: Any,
    out: Path,
) -> dict[str, Any]:
    """The ``meta`` block of metrics.json (n and the training seed from the run facts)."""
    facts = getattr(policy, "run_facts", None) or {}
    return {
        "policy": info,
        "nstep": facts.get("nstep"),
        "train_seed": facts.get("seed"),
        "seed": settings.seed,
        "trials": settings.trials,
        "protocols": names,
        "device": settings.device,
        "threads": torch.get_num_threads(),
        "env_overrides": cfg.get("env") or {},
        "env_config": settings.env.to_dict(),
        "test": {k: getattr(settings, k) for k in _TEST_FIELDS},
        "run_dir": str(run_dir) if run_dir else None,
        "out_dir": str(out.resolve()),
        "created": time.strftime("%Y-%m-%dT%H:%M:%S"),
        "versions": {"torch": torch.__version__},
    }


def _figure_jobs(
    results: Mapping[str, ProtocolResult],
    metrics: Mapping[str, Any],
    settings: EvalSettings,
    run_dir: Any,
    fig_dir: Path,
) -> list[tuple[str, Callable[[], Any]]]:
    """``(file name, draw)`` for every figure the evaluated protocols allow."""
    rts = {name: res.as_tensordict() for name, res in results.items()}
    robot = settings.env.robot
    jobs: list[tuple[str, Callable[[], Any]]] = []

    def add(fname: str, draw: Callable[[Path], Any]) -> None:
        jobs.append((fname, lambda: draw(fig_dir / fname)))

    if "obstacles" in rts:
        add(
            "obstacles_trials.png",
            lambda p: plotting.plot_obstacle_trials(rts["obstacles"], p, robot=robot),
        )
    if any(p in rts for p in PATH_PROTOCOLS):
        add("path_following.png", lambda p: plotting.plot_path_following(rts, p, robot=robot))
    if "multidir" in rts:
        add(
            "multidir_fan.png",
            lambda p: plotting.plot_multidir_fan(rts["multidir"], p, robot=robot),
        )
        add(
            "multidir_completion.png",
            lambda p: plotting.plot_multidir_completion(metrics["multidir"], p),
        )
    if "repeat" in rts:
        add("repeat.png", lambda p: plotting.plot_repeat(rts["repeat"], p, robot=robot))
    if run_dir:
        add("training_curves.png", lambda p: plotting.plot_training_curves(run_dir, p))
    return jobs


def _draw(jobs: Sequence[tuple[str, Callable[[], Any]]]) -> tuple[list[str], dict[str, str]]:
    """Run the figure jobs; a failing figure is recorded, never fatal."""
    figures: list[str] = []
    errors: dict[str, str] = {}
    for fname, job in jobs:
        try:
            if job() is not None:
                figures.append(f"figures/{fname}")
        except Exception as exc:  # a figure must not cost the metrics
            errors[fname] = f"{type(exc).__name__}: {exc}"
    return figures, errors


def run_evaluation(
    cfg: Mapping[str, Any],
    out_dir: str | Path,
    *,
    policy: nn.Module | None = None,
) -> dict[str, Any]:
    """What ``evaluate.py`` does, from its config keys; returns the ``metrics.json`` dict.

    ``cfg`` keys (``conf/evaluate.yaml``): ``checkpoint`` / ``policy``, ``protocol``, ``trials``,
    ``seed``, ``device``, ``threads``, ``env`` (EnvConfig overrides), ``test`` (EvalSettings
    fields), ``save_rollouts``, ``figures``, ``run_dir``, ``progress``. Writes into ``out_dir``:
    ``metrics.json``, ``report.md``, ``trials_<protocol>.csv``, ``rollouts/<protocol>/``
    (memory-mapped TensorDicts) and ``figures/*.png``.

    Raises:
        EvaluationError, PolicyError, CheckpointError (all ``ValueError``): bad input, named.
    """
    t0 = time.perf_counter()
    names = parse_protocols(cfg.get("protocol"))
    settings = settings_from_mapping(cfg)
    _check_options(cfg)
    if cfg.get("threads"):
        torch.set_num_threads(int(cfg["threads"]))
    policy, info = _load(cfg, settings, policy)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    progress = _tqdm_factory(bool(cfg.get("progress")), names)
    results = protocols.evaluate(policy, names, settings, progress)

    run_dir = cfg.get("run_dir") or _guess_run_dir(info.get("path"))
    meta = _meta(cfg, settings, names, policy, info, run_dir, out)
    metrics: dict[str, Any] = {"meta": meta}
    for name, res in results.items():
        metrics[name] = res.summary
        report.write_trials_csv(out / f"trials_{name}.csv", res.trials)
    if cfg.get("save_rollouts", True):
        for name, res in results.items():
            res.save(out / "rollouts" / name)
    figures: list[str] = []
    errors: dict[str, str] = {}
    if cfg.get("figures", True):
        figures, errors = _draw(_figure_jobs(results, metrics, settings, run_dir, out / "figures"))
    meta["figures"] = figures
    if errors:
        meta["figure_errors"] = errors
    meta["wall_time_s"] = round(time.perf_counter() - t0, 3)
    report.write_json(out / "metrics.json", metrics)
    (out / "report.md").write_text(report.render_report(report.jsonable(metrics), figures))
    return report.jsonable(metrics)

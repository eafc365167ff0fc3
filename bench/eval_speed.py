"""Wall time of the evaluation protocols (default: ``multidir``) for a network actor and the
classical controller, optionally against a baseline copy of the code, same run.

    python bench/eval_speed.py                                # 8 x 500 multidir, both policies
    python bench/eval_speed.py --trials 100 --policy classical --profile   # where the time goes
    python bench/eval_speed.py --checkpoint /path/to/best.pt --policy network
    python bench/eval_speed.py --baseline /tmp/old --repeats 2   # old vs new, interleaved

Each timed call is ``deepsea_rl.evaluation.run_protocol(protocol, policy, EvalSettings(trials=N,
seed=S))`` (rollout + per-trial metrics, as ``evaluate.py`` runs it, without writing files).
The network actor is ``make_actor(hidden=(128, 128))`` after ``torch.manual_seed(0)`` unless
``--checkpoint`` names a file; the classical one is ``load_policy("classical")``.

``--baseline DIR``: a folder holding old copies of any of ``classical.py``
(``deepsea_rl/baselines``), ``episodes.py`` (``deepsea_rl/evaluation``), ``env.py`` and
``dynamics.py`` (``deepsea_rl``; an old ``dynamics.py`` is bound into the old ``env.py``, so it
needs one), e.g. ``git show HEAD:deepsea_rl/env.py > DIR/env.py``. They are loaded as
separate modules; the ``old`` variant runs the protocol with them (old classical policy, old
``chunked_rollout``, old ``MiningEnv``), ``new`` with the working tree. Old and new alternate
(``--repeats`` rounds), so machine load hits both alike; the script prints the median seconds
of each, the ratio old/new, and whether the per-trial columns and the per-step records are
bit-identical between the two. ``--compiled-env`` adds a ``compiled`` variant: the working
tree with ``MiningEnv(compile_step=True)`` (after one untimed run that compiles), compared
with ``new`` the same way (it is faster but not bit-identical, so evaluation stays eager).
``--vs-deploy-mirror MODE`` adds the ``--checkpoint`` actor re-deployed with that mirror
(``train.deploy_mirror``; e.g. ``false`` against a mirrored ``best.pt``: what the mirror costs;
the two act differently, so they are not bit-identical). ``--vs-whole-batch`` adds the network
actor acting on the whole batch every step (``whole_batch``: no live-row subsets, the mirrored
half on every row), which must be bit-identical to ``new``. ``--profile``: one cProfile run per
policy (new code), top entries by own time and by cumulative time. ``--repeats 0`` with
``--profile`` only profiles. Not a test.
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import cProfile
import dataclasses
import importlib.util
import io
import json
import pstats
import statistics
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np
import torch
from torch import nn

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from deepsea_rl.allocator import reuse_freed_memory  # noqa: E402
from deepsea_rl.evaluation import EvalSettings, run_protocol  # noqa: E402
from deepsea_rl.evaluation import protocols as _protocols  # noqa: E402
from deepsea_rl.policies import load_policy, policy_info  # noqa: E402

#: Old copies looked for in ``--baseline DIR`` (``rollout.py`` = an old ``episodes.py``).
BASELINE_FILES = ("dynamics.py", "classical.py", "rollout.py", "episodes.py", "env.py")


def _load_module(path: Path, name: str) -> ModuleType:
    """Import ``path`` as a fresh module ``name`` (does not touch ``sys.modules`` entries of
    the package)."""
    spec = importlib.util.spec_from_file_location(name, path)
    if spec is None or spec.loader is None:
        raise SystemExit(f"cannot import {path}")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # dataclasses need the module registered while executing
    spec.loader.exec_module(module)
    return module


def _with_module(name: str, module: ModuleType, path: Path, key: str) -> ModuleType:
    """Import ``path`` while ``sys.modules[name]`` is ``module`` (an old ``env.py`` binds the
    old ``dynamics`` functions this way), then restore the package's own module."""
    saved = sys.modules.get(name)
    sys.modules[name] = module
    try:
        return _load_module(path, f"_eval_speed_old_{key}")
    finally:
        if saved is not None:
            sys.modules[name] = saved


def load_baseline(directory: Path) -> dict[str, ModuleType]:
    """The old modules found in ``directory`` (keys: ``classical``, ``rollout``, ``env``)."""
    found = {}
    for fname in BASELINE_FILES:
        path = directory / fname
        if path.is_file():
            key = "rollout" if fname == "episodes.py" else fname[:-3]
            if key == "env" and "dynamics" in found:
                found[key] = _with_module("deepsea_rl.dynamics", found["dynamics"], path, key)
            else:
                found[key] = _load_module(path, f"_eval_speed_old_{key}")
    if "dynamics" in found and "env" not in found:
        raise SystemExit(f"--baseline {directory}: an old dynamics.py needs an old env.py too")
    if not found:
        raise SystemExit(f"--baseline {directory}: none of {BASELINE_FILES} there")
    if "env" in found:
        rollout = found.get("rollout")
        if rollout is None:  # run the new rollout code on the old env
            rollout = _load_module(ROOT / "deepsea_rl/evaluation/episodes.py", "_eval_speed_cur_ro")
            found["rollout"] = rollout
        rollout.MiningEnv = found["env"].MiningEnv
    return found


def network_policy(checkpoint: str | None) -> nn.Module:
    """The network actor: ``checkpoint`` when given, else a fresh 128x128 actor (seed 0)."""
    if checkpoint:
        return load_policy(Path(checkpoint))
    from deepsea_rl.agent import make_actor

    torch.manual_seed(0)
    policy = load_policy(make_actor(hidden=(128, 128)))
    policy.rowwise = True  # an MLP, as a checkpoint actor is (deepsea_rl.policies)
    return policy


def whole_batch(policy: nn.Module) -> nn.Module:
    """``policy`` acting as before the live-row subsets: on every row of the batch each step,
    and (mirrored actors) the mirror half on every row (``ObstacleFreeMirror.subset_rows``)."""
    from deepsea_rl.td3_parts import ObstacleFreeMirror

    policy = copy.deepcopy(policy)
    policy.rowwise = False
    for module in policy.modules():
        if isinstance(module, ObstacleFreeMirror):
            module.subset_rows = False
    return policy


def classical_policy(settings: EvalSettings, module: ModuleType | None = None) -> nn.Module:
    """``load_policy("classical")``, or the same built from an old ``classical`` module."""
    if module is None:
        return load_policy("classical", env_config=settings.env)
    return load_policy(module.make_classical_policy({}, env_config=settings.env))


@contextlib.contextmanager
def _patched_rollout(module: ModuleType | None) -> Iterator[None]:
    """Run ``run_protocol`` with ``module.chunked_rollout`` (the old rollout) while active."""
    if module is None:
        yield
        return
    saved = _protocols.chunked_rollout
    _protocols.chunked_rollout = module.chunked_rollout
    try:
        yield
    finally:
        _protocols.chunked_rollout = saved


def timed_run(
    protocol: str, policy: nn.Module, settings: EvalSettings, rollout: ModuleType | None = None
) -> tuple[float, Any]:
    """Seconds of one ``run_protocol`` call and its result."""
    with _patched_rollout(rollout):
        start = time.perf_counter()
        result = run_protocol(protocol, policy, settings)
        return time.perf_counter() - start, result


def _bits(t: torch.Tensor) -> torch.Tensor:
    t = t.detach().contiguous().reshape(-1)
    return t.view(torch.uint8) if t.dtype != torch.bool else t


def identical(a: Any, b: Any) -> list[str]:
    """Names of the per-trial columns / per-step records (the trials' own steps, ``valid``)
    that differ bit for bit (NaN = NaN)."""
    bad = []
    if list(a.trials) != list(b.trials):
        bad.append(f"trial columns {list(a.trials)} vs {list(b.trials)}")
    for key in a.trials:
        x, y = np.asarray(a.trials[key]), np.asarray(b.trials.get(key))
        same = x.shape == y.shape and x.dtype == y.dtype
        if same and x.dtype.kind in "biufc":
            same = x.tobytes() == y.tobytes()
        elif same:
            same = bool(np.all(x == y))
        if not same:
            bad.append(f"trials[{key}]")
    if a.steps.batch_size != b.steps.batch_size:
        return [*bad, f"steps shape {tuple(a.steps.batch_size)} vs {tuple(b.steps.batch_size)}"]
    valid = a.steps.get("valid")
    if not torch.equal(valid, b.steps.get("valid")):
        return [*bad, "steps[valid]"]
    for key in a.steps.keys(include_nested=True, leaves_only=True):
        # steps after a trial's end are "whatever the env produced" (frozen rows: see
        # MiningEnv.set_active_rows), so only the trial's own steps must agree
        x, y = a.steps.get(key)[valid], b.steps.get(key)[valid]
        if x.dtype != y.dtype or not torch.equal(_bits(x), _bits(y)):
            bad.append(f"steps[{key}]")
    return bad


def profile_run(protocol: str, policy: nn.Module, settings: EvalSettings, top: int) -> None:
    """One cProfile'd ``run_protocol``: top entries by own time and by cumulative time."""
    prof = cProfile.Profile()
    start = time.perf_counter()
    prof.enable()
    result = run_protocol(protocol, policy, settings)
    prof.disable()
    wall = time.perf_counter() - start
    print(f"  profiled run: {wall:.2f} s (under cProfile), T = {result.steps.batch_size[1]}")
    for order in ("tottime", "cumulative"):
        buf = io.StringIO()
        pstats.Stats(prof, stream=buf).sort_stats(order).print_stats(top)
        text = buf.getvalue()
        body = text[text.find("   ncalls") :] if "   ncalls" in text else text
        print(f"  --- top {top} by {order} ---")
        print(body.rstrip())


def compiled_rollout() -> ModuleType:
    """A private copy of the rollout module whose envs run ``MiningEnv(compile_step=True)``."""
    from deepsea_rl.env import MiningEnv

    module = _load_module(ROOT / "deepsea_rl/evaluation/episodes.py", "_eval_speed_compiled_ro")

    def compiled_env(*args: Any, **kwargs: Any) -> MiningEnv:
        kwargs["compile_step"] = True  # also over rollout's own compile_step=False
        return MiningEnv(*args, **kwargs)

    module.MiningEnv = compiled_env
    return module


def _variants(
    name: str, args: argparse.Namespace, settings: EvalSettings, old: dict[str, ModuleType]
) -> list[tuple[str, nn.Module, ModuleType | None]]:
    """``[(label, policy, rollout module)]``: ``new`` (working tree); with a baseline ``old``
    (old classical module and old rollout / env where the baseline has them); with
    ``--compiled-env`` ``compiled`` (the working tree on compiled env steps)."""
    if name == "network":
        new_pol = old_pol = network_policy(args.checkpoint)
    else:
        new_pol = classical_policy(settings)
        old_pol = classical_policy(settings, old.get("classical")) if old else new_pol
    out: list[tuple[str, nn.Module, ModuleType | None]] = [("new", new_pol, None)]
    if name == "network" and args.vs_deploy_mirror is not None:
        if not args.checkpoint:
            raise SystemExit("--vs-deploy-mirror needs --checkpoint (a trained actor file)")
        mode = {"false": False, "true": True}.get(args.vs_deploy_mirror, args.vs_deploy_mirror)
        spec = {"name": "checkpoint", "path": args.checkpoint, "deploy_mirror": mode}
        out.append((f"mirror_{args.vs_deploy_mirror}", load_policy(spec), None))
    if name == "network" and args.vs_whole_batch:
        out.append(("whole_batch", whole_batch(new_pol), None))
    if old:
        out.append(("old", old_pol, old.get("rollout")))
    if args.compiled_env:
        module = compiled_rollout()
        sec, _ = timed_run(args.protocol, new_pol, settings, module)
        print(f"[{name}] compiled: first run (compiles the env step) {sec:.2f} s", flush=True)
        out.append(("compiled", new_pol, module))
    return out


def _report(name: str, times: dict[str, list[float]], results: dict[str, Any]) -> dict[str, Any]:
    """Medians, ratios to ``new`` and the bit-identity verdicts; printed and returned."""
    med = {label: statistics.median(v) for label, v in times.items() if v}
    low = {label: min(v) for label, v in times.items() if v}
    row: dict[str, Any] = {"policy": name, "seconds": times, "median_s": med, "min_s": low}
    if "new" not in med:
        return row
    print(f"[{name}] new: median {med['new']:.2f} s, min {low['new']:.2f} s")
    for label in med:
        if label == "new":
            continue
        ratio, ratio_min = med[label] / med["new"], low[label] / low["new"]
        diff = identical(results[label], results["new"])
        row[f"{label}_over_new"], row[f"{label}_over_new_min"] = ratio, ratio_min
        row[f"{label}_differences"] = diff
        verdict = "bit-identical to new" if not diff else f"DIFFER from new: {diff}"
        print(
            f"[{name}] {label}: median {med[label]:.2f} s, min {low[label]:.2f} s; {label}/new = "
            f"{ratio:.2f} (medians), {ratio_min:.2f} (minima); {verdict}"
        )
    return row


def bench_policy(
    name: str, args: argparse.Namespace, settings: EvalSettings, old: dict[str, ModuleType]
) -> dict[str, Any]:
    """Time one policy (variants alternating, ``--repeats`` rounds); returns the JSON row."""
    variants = _variants(name, args, settings, old)
    if args.profile:
        print(f"[{name}] cProfile of the new code, {args.protocol} trials={args.trials}")
        profile_run(args.protocol, variants[0][1], settings, args.top)
    times: dict[str, list[float]] = {label: [] for label, _, _ in variants}
    results: dict[str, Any] = {}
    for r in range(args.repeats):
        for label, policy, rollout in variants if r % 2 == 0 else variants[::-1]:
            sec, res = timed_run(args.protocol, policy, settings, rollout)
            times[label].append(sec)
            results.setdefault(label, res)
            t_len = res.steps.batch_size[1]
            print(f"[{name}] round {r + 1} {label}: {sec:.2f} s (T = {t_len})", flush=True)
    return _report(name, times, results)


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """Command-line options (see the module docstring)."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--trials", type=int, default=500, help="trials (per direction for multidir)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--protocol", default="multidir")
    p.add_argument("--policy", choices=("both", "network", "classical"), default="both")
    p.add_argument("--checkpoint", default=None, help="network actor file (default: fresh)")
    p.add_argument("--threads", type=int, default=1, help="torch intra-op threads")
    p.add_argument("--repeats", type=int, default=1, help="timed rounds per variant")
    p.add_argument("--baseline", type=Path, default=None, help="folder of old module copies")
    p.add_argument("--compiled-env", action="store_true", help="also time compile_step=True")
    p.add_argument(
        "--vs-deploy-mirror",
        choices=("false", "true", "obstacle_free"),
        default=None,
        help="also time the --checkpoint actor re-deployed with this mirror (train.deploy_mirror)",
    )
    p.add_argument(
        "--vs-whole-batch",
        action="store_true",
        help="also time the network actor acting on every row (no live-row subsets)",
    )
    p.add_argument("--profile", action="store_true", help="cProfile one run per policy first")
    p.add_argument("--top", type=int, default=30, help="profile entries printed")
    p.add_argument(
        "--default-malloc",
        action="store_true",
        help="leave glibc's malloc as it comes (evaluate.py calls reuse_freed_memory)",
    )
    p.add_argument("--json", type=Path, default=None, help="write the rows here")
    return p.parse_args(argv)


def main(argv: list[str] | None = None) -> None:
    """Run the benchmark."""
    args = parse_args(argv)
    malloc = "default" if args.default_malloc or not reuse_freed_memory() else "reuse"
    print(f"malloc: {malloc} (bench/malloc_reuse.py compares the two)")
    torch.set_num_threads(args.threads)
    settings = EvalSettings(trials=args.trials, seed=args.seed)
    if args.checkpoint:  # the env observes as many obstacles as the actor was trained with
        k = policy_info(load_policy(Path(args.checkpoint))).get("observed_obstacles")
        if isinstance(k, int):
            settings.env = dataclasses.replace(settings.env, observed_obstacles=k)
    old = load_baseline(args.baseline) if args.baseline else {}
    names = ("network", "classical") if args.policy == "both" else (args.policy,)
    with open("/proc/loadavg") as fh:
        load_start = fh.read().split()[:3]
    rows = [bench_policy(name, args, settings, old) for name in names]
    with open("/proc/loadavg") as fh:
        load_end = fh.read().split()[:3]
    print(f"load average at start {' '.join(load_start)}, at end {' '.join(load_end)}")
    if args.json:
        meta = {"args": {k: str(v) for k, v in vars(args).items()}, "torch": torch.__version__}
        meta["malloc"] = malloc
        meta["loadavg"] = {"start": load_start, "end": load_end}
        args.json.write_text(json.dumps({"meta": meta, "rows": rows}, indent=2))


if __name__ == "__main__":
    main()

"""Throughput of the batched ``MiningEnv`` against a per-episode NumPy/Python reference.

Measures, in one run and on the same machine:

* ``env``: env control steps per second of :class:`deepsea_rl.env.MiningEnv` (scenario ``dte``,
  pre-generated random actions, an ``env.step_and_maybe_reset`` loop so partial auto-resets are
  included), eager and with ``MiningEnv(compile_step=True)`` (``torch.compile`` of the pure
  transition: physics, geometry, reward, observation);
* ``physics``: the pure physics core :func:`deepsea_rl.dynamics.control_step` alone (pre-generated
  commands, xi and resistance), eager and compiled, so env overhead vs physics is visible;
* ``reference``: :class:`numpy_reference.ReferenceMiningEnv` (one episode at a time, as many
  episodes back to back as fit in the time budget), full env step and physics only.

One control step = 10 physics substeps (0.5 s of simulated time). "steps/s" always counts env
control steps (a batched call on ``num_envs`` envs counts ``num_envs`` steps). Each figure is the
median of ``--repeats`` timed windows of ``--seconds`` each, after a warm-up. The machines are
shared and noisy: read the ratios (batched / reference, measured in the same run), not the
absolute numbers.

Usage::

    PYTHONPATH=. .venv/bin/python bench/env_throughput.py --sizes 1 64 1024 4096 --seconds 2
"""

from __future__ import annotations

import argparse
import datetime as _dt
import functools
import importlib.util
import inspect
import json
import math
import os
import platform
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
if str(HERE) not in sys.path:
    sys.path.insert(0, str(HERE))
if importlib.util.find_spec("deepsea_rl") is None:  # running from a checkout, not installed
    sys.path.append(str(ROOT))

from numpy_reference import ReferenceMiningEnv  # noqa: E402

from deepsea_rl.config import EnvConfig  # noqa: E402
from deepsea_rl.dynamics import (  # noqa: E402
    DynamicsParams,
    PhysicsConstants,
    control_step,
    draw_step_noise,
    initial_state,
)
from deepsea_rl.env import MiningEnv  # noqa: E402

SCENARIO = "dte"
NUM_ACTION_BATCHES = 16  # pre-generated random inputs, cycled


# ---------------------------------------------------------------------- timing
def time_windows(step: Callable[[], None], seconds: float, repeats: int) -> list[float]:
    """Call ``step`` in ``repeats`` windows of about ``seconds`` each; calls/s per window."""
    rates = []
    for _ in range(repeats):
        calls = 0
        start = time.perf_counter()
        deadline = start + seconds
        while True:
            step()
            calls += 1
            now = time.perf_counter()
            if now >= deadline:
                break
        rates.append(calls / (now - start))
    return rates


def warm_up(step: Callable[[], None], seconds: float, min_calls: int = 3) -> float:
    """First call (compilation happens here) timed alone, then ``seconds`` of warm-up calls.

    Returns the duration of the first call (s).
    """
    start = time.perf_counter()
    step()
    first = time.perf_counter() - start
    deadline = time.perf_counter() + seconds
    calls = 1
    while calls < min_calls or time.perf_counter() < deadline:
        step()
        calls += 1
    return first


# ---------------------------------------------------------------------- measurements
def bench_reference(seconds: float, repeats: int, warmup: float, seed: int = 0) -> dict:
    """Reference env steps/s (episodes back to back, resets included) and physics-only steps/s."""
    rng = np.random.default_rng(seed)
    actions = rng.uniform(-1.0, 1.0, size=(NUM_ACTION_BATCHES, 4))
    env = ReferenceMiningEnv(SCENARIO, seed=seed)
    env.reset()
    counter = {"i": 0, "episodes": 0}

    def env_step() -> None:
        i = counter["i"]
        counter["i"] = i + 1
        _, _, done, _ = env.step(actions[i % NUM_ACTION_BATCHES])
        if done:
            env.reset()
            counter["episodes"] += 1

    warm_up(env_step, warmup)
    counter["i"] = counter["episodes"] = 0
    env_rates = time_windows(env_step, seconds, repeats)
    steps, episodes = counter["i"], counter["episodes"]

    # physics only: pre-drawn commands, xi and resistance, like the torch physics measurement
    wmax = env.wheel_speed_max
    cmds = (wmax * (actions + 1.0) / 2.0).tolist()
    draws = [env.draw_step_noise() for _ in range(NUM_ACTION_BATCHES)]
    phys = ReferenceMiningEnv(SCENARIO, seed=seed)
    phys.reset()

    def physics_step() -> None:
        i = counter["i"]
        counter["i"] = i + 1
        xi, resistance = draws[i % NUM_ACTION_BATCHES]
        phys.advance(cmds[i % NUM_ACTION_BATCHES], xi, resistance)

    warm_up(physics_step, warmup)
    physics_rates = time_windows(physics_step, seconds, repeats)
    return {
        "env_repeats": env_rates,
        "env_steps_per_s": statistics.median(env_rates),
        "episodes_completed": episodes,
        "steps_timed": steps,
        "physics_repeats": physics_rates,
        "physics_steps_per_s": statistics.median(physics_rates),
    }


def merge_reference(runs: list[dict]) -> dict:
    """Pool the reference windows measured through the run (median and spread)."""
    env = [x for r in runs for x in r["env_repeats"]]
    phys = [x for r in runs for x in r["physics_repeats"]]
    return {
        "env_steps_per_s": statistics.median(env),
        "physics_steps_per_s": statistics.median(phys),
        "env_windows": env,
        "physics_windows": phys,
        "env_spread": [min(env), max(env)],
        "episodes_completed": sum(r["episodes_completed"] for r in runs),
        "steps_timed": sum(r["steps_timed"] for r in runs),
    }


def stagger_step_counters(env: MiningEnv, generator: torch.Generator) -> bool:
    """Spread the envs' step counters over [0, max_steps) so timeouts (and auto-resets) arrive
    at the steady-state rate of a long-running collector, not all at step 600.

    Touches ``MiningEnv._steps`` (private); returns False (and changes nothing) if it is absent.
    """
    steps = getattr(env, "_steps", None)
    if not isinstance(steps, torch.Tensor):
        return False
    env._steps = torch.randint(
        0, env.config.max_steps, steps.shape, generator=generator, dtype=steps.dtype
    ).to(steps.device)
    return True


def compile_kwargs() -> dict | None:
    """Constructor kwargs that make ``MiningEnv`` compile its own step, or None if it can't.

    ``MiningEnv(compile_step=True)`` wraps the pure transition (physics, geometry, reward,
    observation) in ``torch.compile``. A plain ``compile=`` kwarg is *not* used: TorchRL's
    ``EnvBase`` metaclass pops it before ``MiningEnv.__init__`` sees it and compiles the whole
    ``step_and_maybe_reset`` instead (see ``--torchrl-compile``).
    """
    if "compile_step" in inspect.signature(MiningEnv.__init__).parameters:
        return {"compile_step": True}
    return None


def make_env_stepper(num_envs: int, mode: str, warmup: float, stagger: bool) -> tuple:
    """A warmed-up ``step()`` (one ``step_and_maybe_reset`` on random actions) and its facts.

    ``mode``: 'eager', 'compiled' (``MiningEnv``'s own compiled step) or 'torchrl-compile'
    (TorchRL's ``compile=True`` env argument: ``torch.compile`` of ``step_and_maybe_reset``);
    '<mode> torchrl-reset': the same with ``MiningEnv(fast_autoreset=False)`` (TorchRL's
    full-batch reset and ``where`` merge instead of the env's by-row auto-reset).
    """
    gen = torch.Generator().manual_seed(1234 + num_envs)
    base, _, reset = mode.partition(" ")
    kwargs = {
        "eager": {},
        "compiled": compile_kwargs() or {},
        "torchrl-compile": {"compile": True},
    }[base]
    if reset == "torchrl-reset":
        kwargs = {**kwargs, "fast_autoreset": False}
    start = time.perf_counter()
    env = MiningEnv(EnvConfig(scenario=SCENARIO, num_envs=num_envs), seed=0, **kwargs)
    td = env.reset()
    build_s = time.perf_counter() - start
    staggered = stagger and stagger_step_counters(env, gen)
    actions = torch.rand(NUM_ACTION_BATCHES, num_envs, 4, generator=gen) * 2.0 - 1.0
    state = {"td": td, "i": 0, "done": torch.zeros((), dtype=torch.int64)}

    def step() -> None:
        i = state["i"]
        state["i"] = i + 1
        td = state["td"]
        td.set("action", actions[i % NUM_ACTION_BATCHES])
        out, state["td"] = env.step_and_maybe_reset(td)
        state["done"] += out.get(("next", "done")).sum()

    first = warm_up(step, warmup, min_calls=3 if base == "eager" else 20)
    state["i"] = 0
    state["done"].zero_()
    facts = {
        "first_call_s": first,
        "build_and_reset_s": build_s,
        "staggered_step_counters": staggered,
        "constructor_kwargs": sorted(kwargs),
    }
    return step, state, facts


def bench_envs(
    num_envs: int, modes: list[str], seconds: float, repeats: int, warmup: float, stagger: bool
) -> dict[str, dict]:
    """``MiningEnv`` env steps/s per mode, the modes' timed windows interleaved (A B A B ...)."""
    steppers = {m: make_env_stepper(num_envs, m, warmup, stagger) for m in modes}
    rates: dict[str, list[float]] = {m: [] for m in modes}
    for _ in range(repeats):
        for m, (step, _, _) in steppers.items():
            rates[m] += time_windows(step, seconds, 1)
    out = {}
    for m, (_, state, facts) in steppers.items():
        calls, done = state["i"], int(state["done"])
        out[m] = {
            "batched_calls_per_s": statistics.median(rates[m]),
            "steps_per_s": statistics.median(rates[m]) * num_envs,
            "repeats_steps_per_s": [r * num_envs for r in rates[m]],
            "episodes_ended_per_1k_steps": 1000.0 * done / max(1, calls * num_envs),
            **facts,
        }
    return out


def bench_physics(
    num_envs: int,
    fn: Callable,
    seconds: float,
    repeats: int,
    warmup: float,
    tracks_first: bool = False,
) -> dict:
    """Pure ``control_step`` env steps/s with pre-generated commands, xi and resistance.

    ``tracks_first``: the inputs and state in ``control_step(track_dim=0)``'s layout (what the
    compiled env step runs), pre-transposed outside the timing.
    """
    gen = torch.Generator().manual_seed(4321 + num_envs)
    params = DynamicsParams()
    c = PhysicsConstants.from_params(params)
    f_rand = torch.rand(num_envs, generator=gen) * params.soil.random_resistance_max
    draws = [draw_step_noise(num_envs, params, f_rand, gen) for _ in range(NUM_ACTION_BATCHES)]
    wmax = params.robot.wheel_speed_max
    cmds = wmax * torch.rand(NUM_ACTION_BATCHES, num_envs, 4, generator=gen)
    s0 = initial_state(num_envs)
    if tracks_first:
        draws = [(xi.permute(1, 2, 0).contiguous(), r) for xi, r in draws]
        cmds = cmds.transpose(1, 2).contiguous()
        s0 = s0._replace(wheel_speed=s0.wheel_speed.t().contiguous(), slip=s0.slip.t().contiguous())
    state = {"s": s0, "i": 0}

    def step() -> None:
        i = state["i"] % NUM_ACTION_BATCHES
        state["i"] += 1
        xi, resistance = draws[i]
        state["s"] = fn(state["s"], cmds[i], xi, resistance, c)

    first = warm_up(step, warmup)
    rates = time_windows(step, seconds, repeats)
    if not bool(torch.isfinite(state["s"].speed).all()):
        raise RuntimeError(f"physics produced non-finite speeds at num_envs={num_envs}")
    return {
        "batched_calls_per_s": statistics.median(rates),
        "steps_per_s": statistics.median(rates) * num_envs,
        "repeats_steps_per_s": [r * num_envs for r in rates],
        "first_call_s": first,
    }


# ---------------------------------------------------------------------- report
def machine_info() -> dict:
    model = platform.processor() or ""
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    model = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    try:
        usable = len(os.sched_getaffinity(0))
    except AttributeError:
        usable = os.cpu_count()
    return {
        "torch": torch.__version__,
        "numpy": np.__version__,
        "python": platform.python_version(),
        "platform": platform.platform(),
        "cpu_model": model,
        "cpu_count": os.cpu_count(),
        "cpus_usable": usable,
        "torch_threads": torch.get_num_threads(),
        "torch_interop_threads": torch.get_num_interop_threads(),
        "load_average": os.getloadavg() if hasattr(os, "getloadavg") else None,
    }


def fmt_rate(x: float) -> str:
    return f"{x:,.0f}" if x >= 100 else f"{x:,.1f}"


def print_table(rows: list[dict], ref: dict) -> None:
    print()
    print(
        "reference (bench/numpy_reference.py, one episode at a time, float64 Python): "
        f"env {fmt_rate(ref['env_steps_per_s'])} steps/s, "
        f"physics only {fmt_rate(ref['physics_steps_per_s'])} steps/s"
    )
    lo, hi = ref["env_spread"]
    print(
        f"  median of {len(ref['env_windows'])} windows spread through the run; env range "
        f"{fmt_rate(lo)}-{fmt_rate(hi)} steps/s ({ref['episodes_completed']} episodes completed)"
    )
    print(
        "x ref: env rows vs the reference env step, physics rows vs the reference physics; "
        "phys %: share of the env step time spent in physics (same mode)"
    )
    header = (
        f"{'num_envs':>8}  {'mode':<30} {'steps/s':>12} {'x ref':>9} {'calls/s':>10} "
        f"{'phys %':>7} {'1st call s':>10}"
    )
    print(header)
    print("-" * len(header))
    for r in rows:
        share = f"{100 * r['physics_share']:.0f}%" if r.get("physics_share") is not None else ""
        print(
            f"{r['num_envs']:>8}  {r['mode']:<30} {fmt_rate(r['steps_per_s']):>12} "
            f"{r['ratio_vs_reference']:>9.2f} {r['batched_calls_per_s']:>10.1f} {share:>7} "
            f"{r['first_call_s']:>10.2f}"
        )


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--sizes", type=int, nargs="+", default=[1, 64, 1024, 4096], help="num_envs")
    p.add_argument("--seconds", type=float, default=2.0, help="length of one timed window (s)")
    p.add_argument("--repeats", type=int, default=3, help="timed windows per figure (median)")
    p.add_argument("--warmup", type=float, default=0.5, help="warm-up after the first call (s)")
    p.add_argument(
        "--compile",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="--compile: compiled only; --no-compile: eager only; default: both",
    )
    p.add_argument(
        "--torchrl-compile",
        action="store_true",
        help="also time MiningEnv(compile=True): TorchRL's torch.compile of step_and_maybe_reset",
    )
    p.add_argument(
        "--torchrl-reset",
        action="store_true",
        help="also time each env mode with MiningEnv(fast_autoreset=False): TorchRL's own "
        "full-batch auto-reset",
    )
    p.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's)")
    p.add_argument("--no-physics", action="store_true", help="skip the physics-only rows")
    p.add_argument(
        "--stagger",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="spread env step counters so timeouts/auto-resets occur at the steady-state rate",
    )
    p.add_argument(
        "--json",
        type=Path,
        default=HERE / "results" / "env_throughput.json",
        help="where to write the results (default: bench/results/env_throughput.json)",
    )
    args = p.parse_args(argv)
    if any(n < 1 for n in args.sizes):
        p.error(f"--sizes must be >= 1, got {args.sizes}")
    if not (math.isfinite(args.seconds) and args.seconds > 0) or args.repeats < 1:
        p.error("--seconds must be > 0 and --repeats >= 1")
    if args.threads is not None and args.threads < 1:
        p.error("--threads must be >= 1")
    return args


def select_modes(args: argparse.Namespace) -> tuple[list[str], list[str], list[str]]:
    """``(physics modes, env modes, notes)`` from ``--compile`` / ``--torchrl-compile``."""
    modes = {None: ["eager", "compiled"], True: ["compiled"], False: ["eager"]}[args.compile]
    env_modes = list(modes)
    notes = []
    if "compiled" in env_modes and compile_kwargs() is None:
        env_modes.remove("compiled")
        notes.append("MiningEnv has no compile_step flag: 'env compiled' skipped")
    if args.torchrl_compile:
        env_modes.append("torchrl-compile")
    if args.torchrl_reset:
        if "fast_autoreset" not in inspect.signature(MiningEnv.__init__).parameters:
            notes.append("MiningEnv has no fast_autoreset flag: '--torchrl-reset' skipped")
        else:
            env_modes += [f"{m} torchrl-reset" for m in list(env_modes)]
    return modes, env_modes, notes


def print_header(args: argparse.Namespace, info: dict) -> None:
    print(
        f"deepsea_rl env throughput: scenario {SCENARIO}, torch {info['torch']}, "
        f"{info['torch_threads']} torch threads, {info['cpus_usable']}/{info['cpu_count']} CPUs "
        f"({info['cpu_model']})"
    )
    print(
        "one control step = 10 physics substeps (dt 0.05 s, 0.5 s simulated); steps/s = env "
        "control steps per second summed over the batch (num_envs x batched calls/s)"
    )
    print(
        f"median of {args.repeats} x {args.seconds:g} s windows; shared machine: compare "
        "ratios, not absolute numbers",
        flush=True,
    )


def bench_size(
    n: int,
    args: argparse.Namespace,
    env_modes: list[str],
    modes: list[str],
    physics_fns: dict[str, Callable | None],
) -> list[dict]:
    """The env rows (with their physics share) then the physics rows of one ``num_envs``."""
    env_rows, phys_rows = {}, {}
    measured = bench_envs(n, env_modes, args.seconds, args.repeats, args.warmup, args.stagger)
    for mode, r in measured.items():
        env_rows[mode] = {"num_envs": n, "mode": f"env {mode}", "kind": "env", **r}
        print(
            f"  n={n} env {mode}: {fmt_rate(r['steps_per_s'])} steps/s "
            f"(first call {r['first_call_s']:.1f} s)",
            file=sys.stderr,
        )
    if "eager" in measured and "compiled" in measured:
        ratio = measured["compiled"]["steps_per_s"] / measured["eager"]["steps_per_s"]
        print(f"  n={n} compiled / eager (interleaved windows): {ratio:.2f}", file=sys.stderr)
    for mode in measured:
        slow = measured.get(f"{mode} torchrl-reset")
        if slow is not None:
            ratio = measured[mode]["steps_per_s"] / slow["steps_per_s"]
            print(f"  n={n} {mode}: by-row / TorchRL auto-reset: {ratio:.2f}", file=sys.stderr)
    for mode in [] if args.no_physics else modes:
        r = bench_physics(
            n, physics_fns[mode], args.seconds, args.repeats, args.warmup, mode == "compiled"
        )
        phys_rows[mode] = {"num_envs": n, "mode": f"physics {mode}", "kind": "physics", **r}
        print(f"  n={n} physics {mode}: {fmt_rate(r['steps_per_s'])} steps/s", file=sys.stderr)
    rows = []
    for mode, r in env_rows.items():
        base = mode.partition(" ")[0]
        r["compiled"] = base != "eager"
        r["fast_autoreset"] = not mode.endswith("torchrl-reset")
        phys = phys_rows.get(base)
        r["physics_share"] = r["steps_per_s"] / phys["steps_per_s"] if phys else None
        rows.append(r)
    for mode, r in phys_rows.items():
        r["compiled"] = mode == "compiled"
        rows.append(r)
    return rows


def load_note(info: dict) -> str | None:
    """A warning when many torch threads meet a loaded machine (OpenMP contention)."""
    load = info.get("load_average")
    if info["torch_threads"] > 1 and load and load[0] >= 0.75 * (info["cpus_usable"] or 1):
        return (
            f"load average {load[0]:.1f} on {info['cpus_usable']} CPUs with "
            f"{info['torch_threads']} torch threads: OpenMP contention can slow torch many-fold "
            "here; compare with --threads 1"
        )
    return None


def write_result(path: Path, result: dict) -> None:
    """Write ``result`` as JSON atomically (a temporary file renamed over ``path``)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(result, indent=2) + "\n")
    tmp.replace(path)


def main(argv: list[str] | None = None) -> dict:
    args = parse_args(argv)
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    modes, env_modes, notes = select_modes(args)
    info = machine_info()
    print_header(args, info)

    t_start = time.perf_counter()
    ref_runs = [bench_reference(args.seconds, args.repeats, args.warmup)]
    print(f"  reference: env {fmt_rate(ref_runs[0]['env_steps_per_s'])} steps/s", file=sys.stderr)
    # compiled physics as the compiled env step runs it: tracks first (vectorised over the batch)
    compiled_physics = (
        torch.compile(functools.partial(control_step, track_dim=0), dynamic=False)
        if "compiled" in modes
        else None
    )
    physics_fns = {"eager": control_step, "compiled": compiled_physics}
    rows = []
    for n in args.sizes:
        rows += bench_size(n, args, env_modes, modes, physics_fns)
        # the reference again after every size (one window) and at the end (all repeats): on a
        # shared machine the load drifts, and the ratios use the median of all these windows
        last = n == args.sizes[-1]
        ref_runs.append(
            bench_reference(args.seconds, args.repeats if last else 1, args.warmup, seed=n)
        )
    ref = merge_reference(ref_runs)
    for r in rows:
        base = ref["env_steps_per_s"] if r["kind"] == "env" else ref["physics_steps_per_s"]
        r["ratio_vs_reference"] = r["steps_per_s"] / base

    print_table(rows, ref)
    note = load_note(info)
    if note is not None:
        notes.append(note)
    for note in notes:
        print(f"note: {note}")
    info_end = os.getloadavg() if hasattr(os, "getloadavg") else None
    result = {
        "benchmark": "env_throughput",
        "timestamp": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "machine": {**info, "load_average_end": info_end},
        "settings": {
            "scenario": SCENARIO,
            "sizes": args.sizes,
            "seconds": args.seconds,
            "repeats": args.repeats,
            "warmup_s": args.warmup,
            "env_modes": env_modes,
            "physics_modes": modes,
            "stagger_step_counters": args.stagger,
            "substeps_per_control_step": EnvConfig().robot.substeps,
            "unit": "env control steps per second, summed over the batch",
        },
        "reference": ref,
        "results": rows,
        "notes": notes,
        "total_wall_s": time.perf_counter() - t_start,
    }
    write_result(args.json, result)
    print(f"wrote {args.json}")
    return result


if __name__ == "__main__":
    main()

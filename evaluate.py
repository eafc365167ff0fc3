"""Run the SPEC §6 evaluation protocols on one policy (Hydra app, ``conf/evaluate.yaml``).

Examples::

    python evaluate.py checkpoint=outputs/train/.../checkpoints/final.pt
    python evaluate.py policy=straight protocol=straight,s_path,s_tight trials=100 seed=1
    python evaluate.py policy=classical env.noise.mu=0.2

Writes ``metrics.json``, ``report.md``, ``trials_<protocol>.csv``, ``rollouts/<protocol>/`` and
``figures/*.png`` into the Hydra run directory and prints a summary table. Bad input (missing or
incompatible checkpoint, unknown protocol or policy, ``trials < 1``) prints ``error: ...`` and
exits with status 2.
"""

from __future__ import annotations

import re
import sys

import hydra
from omegaconf import DictConfig

from deepsea_rl.allocator import reuse_freed_memory

EXIT_BAD_INPUT = 2


def _listify_protocol_arg(argv: list[str]) -> list[str]:
    """``protocol=a,b`` -> ``protocol=[a,b]`` (Hydra would read it as a sweep) unless multirun."""
    if any(a in ("-m", "--multirun") for a in argv):
        return argv
    out = []
    for arg in argv:
        m = re.fullmatch(r"(\+{0,2}protocol)=([^\[\]'\"]*,[^\[\]'\"]*)", arg)
        out.append(f"{m.group(1)}=[{m.group(2)}]" if m else arg)
    return out


def _print_summary(metrics: dict, out_dir: str) -> None:
    from deepsea_rl.evaluation.report import markdown_table

    rows = []
    for name in metrics["meta"]["protocols"]:
        s = metrics[name]
        comp, coll = s.get("completion_rate"), s.get("collision_rate")
        if isinstance(comp, dict):
            comp, coll = comp["average"], coll["average"]

        def f(v, spec):
            return "-" if v is None else format(v, spec)

        rows.append(
            (
                name,
                s["n_trials"],
                f(comp, ".1%"),
                f(coll, ".1%"),
                f(s.get("deviation"), ".3f"),
                f(s.get("average_speed"), ".3f"),
                f(s.get("wall_time_s"), ".1f"),
            )
        )
    header = ("protocol", "trials", "completion", "collision", "deviation m", "speed m/s", "wall s")
    print(markdown_table(header, rows))
    path = metrics["meta"].get("policy", {}).get("path")
    if path:
        print(f"policy: {path}")
    print(f"outputs: {out_dir}")


@hydra.main(version_base="1.3", config_path="conf", config_name="evaluate")
def main(cfg: DictConfig) -> None:
    from hydra.core.hydra_config import HydraConfig
    from omegaconf import OmegaConf
    from omegaconf.errors import OmegaConfBaseException

    out_dir = HydraConfig.get().runtime.output_dir
    try:
        plain = OmegaConf.to_container(cfg, resolve=True)
        from deepsea_rl.evaluation import run_evaluation

        metrics = run_evaluation(plain, out_dir)
    except (ValueError, OmegaConfBaseException) as err:  # EvaluationError, Policy/CheckpointError
        print(f"error: {err}", file=sys.stderr)
        sys.exit(EXIT_BAD_INPUT)
    for name, problem in metrics["meta"].get("figure_errors", {}).items():
        print(f"warning: figure {name} failed: {problem}", file=sys.stderr)
    _print_summary(metrics, out_dir)


if __name__ == "__main__":
    sys.argv = _listify_protocol_arg(sys.argv)
    reuse_freed_memory()  # glibc keeps freed tensors' memory: fewer page faults, same numbers
    main()

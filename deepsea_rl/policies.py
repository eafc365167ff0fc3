"""Policies the evaluation protocols can run, behind the actor's interface.

Every policy is a TensorDict module: it reads ``"observation"`` ``[B, 12]`` (an actor trained
with ``env.observed_obstacles=k``: ``[B, 12 + 2 (k - 1)]``; and, if it says so in its
``in_keys``, privileged keys such as ``"pose"``, ``"target"`` or ``("layout", "obstacles")``
that the evaluation rollout also puts in the tensordict) and writes ``"action"`` ``[B, 4]`` in
``[-1, 1]`` (tracks L1 L2 R1 R2). A policy may define ``bind(env)`` (or ``bind_env(env)``); the
rollout calls it once, after the reset, with the :class:`~deepsea_rl.env.MiningEnv` it will drive
(each env of that batch runs exactly one episode, so this is also the place to reset any
controller state). A policy that reads more than the observation should say so with
``privileged = True``; ``policy_info["privileged"]`` records it in the report.

:func:`load_policy` turns a *spec* into such a module:

* a registered name: ``"straight"`` (full command on every track, ``a = +1``), ``"classical"``
  / ``"classical_privileged"`` (the classical baseline of :mod:`deepsea_rl.baselines.classical`,
  imported lazily) or any name added with :func:`register_policy`;
* a training checkpoint (``deepsea_rl.checkpoint/1`` dict, see :mod:`deepsea_rl.checkpoint`:
  ``best.pt``, ``final.pt``, ``last.pt``, an ``actor_<frames>.pt`` snapshot) or a training run
  directory (its ``checkpoints/best.pt``, else the newest ``checkpoints/{final,last}.pt``; see
  :func:`deepsea_rl.checkpoint.resolve_policy_checkpoint`), loaded with
  ``torch.load(weights_only=True)``;
* an exported actor file: a ``torch.export`` program (``.pt2``, e.g. a run's
  ``actor_exported.pt2``; its pickled members must load under ``weights_only=True``, see
  :func:`deepsea_rl.export.load_exported_actor`) or a TorchScript module (``.ts``,
  ``torch.jit.save``);
* a whole pickled ``nn.Module`` (``torch.save(actor)``) only with ``allow_unsafe=True``
  (``allow_unsafe=true`` on the ``evaluate.py`` command line): **unpickling it runs any code the
  file holds**, so it is refused by default;
* a mapping ``{"name": ..., **options}`` (the Hydra ``policy`` group); ``name: checkpoint``
  takes the file from ``path`` (and the opt-in from ``allow_unsafe``).

Every loaded policy carries ``policy.policy_info``: a JSON-able dict (``name``, ``kind``,
``path``, ``privileged_keys``, the checkpoint's training ``config`` if any) that the evaluation
writes into ``metrics.json``.
"""

from __future__ import annotations

import inspect
import math
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictModuleBase
from torch import nn

from deepsea_rl.checkpoint import (
    FORMAT,
    CheckpointError,
    load_actor,
    read_run_facts,
    resolve_policy_checkpoint,
    safe_load,
)
from deepsea_rl.observation import observation_dim, observed_obstacles_of

__all__ = [
    "PolicyError",
    "ConstantPolicy",
    "register_policy",
    "available_policies",
    "load_policy",
    "policy_info",
]

ACTION_DIM = 4
OBS_DIM = 12
CHECKPOINT_SUFFIXES = (".pt", ".pth", ".ckpt", ".pt2", ".ts")


class PolicyError(ValueError):
    """A policy spec names no known policy, or the policy cannot be built."""


class ConstantPolicy(TensorDictModuleBase):
    """Scripted policy holding one action on every track (``straight``: ``value = +1``)."""

    def __init__(self, value: float | list[float] = 1.0) -> None:
        super().__init__()
        action = torch.as_tensor(value, dtype=torch.float32).flatten()
        if action.numel() == 1:
            action = action.expand(ACTION_DIM).clone()
        if action.numel() != ACTION_DIM or not bool(torch.isfinite(action).all()):
            raise PolicyError(f"constant action must be 1 or {ACTION_DIM} finite numbers: {value}")
        if bool((action.abs() > 1).any()):
            raise PolicyError(f"constant action must lie in [-1, 1], got {action.tolist()}")
        self.register_buffer("value", action)
        self.in_keys = ["observation"]
        self.out_keys = ["action"]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        obs = tensordict.get("observation")
        tensordict.set("action", self.value.to(obs.device).expand(*obs.shape[:-1], ACTION_DIM))
        return tensordict


def _straight(cfg: Mapping[str, Any]) -> TensorDictModuleBase:
    unknown = sorted(set(cfg) - {"value"})
    if unknown:
        raise PolicyError(f"unknown option(s) {unknown} of policy 'straight'; known: ['value']")
    return ConstantPolicy(cfg.get("value", 1.0))


def _classical_factory(name: str) -> Callable[..., TensorDictModuleBase]:
    """Lazy factory of the classical baseline ``name`` (``deepsea_rl.baselines.classical``)."""

    def factory(cfg: Mapping[str, Any], env_config: Any = None) -> TensorDictModuleBase:
        try:
            from deepsea_rl.baselines.classical import make_classical_policy
        except Exception as exc:  # ImportError, or an error inside the baseline module
            raise PolicyError(
                f"policy {name!r} is unavailable: importing "
                "deepsea_rl.baselines.classical.make_classical_policy failed "
                f"({type(exc).__name__}: {exc})"
            ) from None
        return make_classical_policy({**cfg, "name": name}, env_config=env_config)

    return factory


_REGISTRY: dict[str, Callable[..., TensorDictModuleBase]] = {
    "straight": _straight,
    "classical": _classical_factory("classical"),
    "classical_privileged": _classical_factory("classical_privileged"),
}


def register_policy(
    name: str, factory: Callable[..., TensorDictModuleBase], overwrite: bool = False
) -> None:
    """Register ``factory(cfg) -> policy`` under ``name`` (``cfg``: the spec's other options).

    A factory with an ``env_config`` parameter also receives the evaluation's
    :class:`~deepsea_rl.config.EnvConfig` (or ``None``).
    """
    if not isinstance(name, str) or not name or name == "checkpoint":
        raise PolicyError(
            f"policy name must be a non-empty string other than 'checkpoint': {name!r}"
        )
    if name in _REGISTRY and not overwrite:
        raise PolicyError(f"policy {name!r} is already registered (pass overwrite=True)")
    if not callable(factory):
        raise PolicyError(f"policy factory for {name!r} must be callable, got {factory!r}")
    _REGISTRY[name] = factory


def available_policies() -> list[str]:
    """Registered policy names (plus ``checkpoint``, which takes a file)."""
    return sorted(_REGISTRY) + ["checkpoint"]


def policy_info(policy: nn.Module) -> dict[str, Any]:
    """The ``policy_info`` dict of a loaded policy (a minimal one for a bare module)."""
    info = getattr(policy, "policy_info", None)
    if isinstance(info, dict):
        return info
    return {"name": type(policy).__name__, "kind": "module", "privileged_keys": _privileged(policy)}


def _privileged(policy: nn.Module) -> list[str]:
    keys = getattr(policy, "in_keys", ["observation"]) or ["observation"]
    out = []
    for key in keys:
        name = "/".join(key) if isinstance(key, tuple) else str(key)
        if name != "observation":
            out.append(name)
    return out


def _eval(module: nn.Module) -> nn.Module:
    """``module.eval()``, stepping around ``torch.export`` modules inside it.

    An exported program's ``.module()`` raises ``NotImplementedError`` from ``train()`` /
    ``eval()``; its graph is fixed (traced in eval mode), so it is left as it is and every other
    submodule is put in eval mode.
    """
    try:
        module.train(False)
    except NotImplementedError:
        for child in module.children():
            _eval(child)
    return module


def _finish(policy: nn.Module, info: dict[str, Any]) -> nn.Module:
    keys = _privileged(policy)
    info = {
        "privileged_keys": keys,
        "privileged": bool(keys) or bool(getattr(policy, "privileged", False)),
        **info,
    }
    policy.policy_info = info
    return _eval(policy)


def _wrap_module(module: nn.Module) -> TensorDictModuleBase:
    if isinstance(module, TensorDictModuleBase):
        return module
    return TensorDictModule(module, in_keys=["observation"], out_keys=["action"])


def _width_candidates(policy: nn.Module) -> list[int]:
    """Observed-obstacle counts ``k`` to try on a loaded module: the one its first 2-D weight's
    input width names (an MLP actor's first layer), then 1 ... 8."""
    guess: list[int] = []
    try:
        for param in policy.parameters():
            if param.dim() == 2:
                guess.append(observed_obstacles_of(int(param.shape[1])))
                break
    except (NotImplementedError, RuntimeError, ValueError):
        guess = []
    return guess + [k for k in range(1, 9) if k not in guess]


def _check_module_io(policy: nn.Module, path: Path) -> int:
    """Run the module once on a dummy observation; it must write a finite [1, 4] action.

    Tries the width ``12 + 2 (k - 1)`` its first layer takes (an actor trained with
    ``env.observed_obstacles = k``; the SPEC width 12 is k = 1), then k = 1 ... 8; returns the
    ``k`` whose width the module takes.
    """
    from tensordict import TensorDict

    first: Exception | None = None
    for k in _width_candidates(policy):
        td = TensorDict({"observation": torch.zeros(1, observation_dim(k))}, batch_size=[1])
        try:
            with torch.no_grad():
                out = policy(td)
            action = (out if out is not None else td).get("action")
        except Exception as exc:
            first = first or exc
            continue
        if tuple(action.shape) != (1, ACTION_DIM):
            raise CheckpointError(
                f"exported actor {str(path)!r} writes an action of shape "
                f"{tuple(action.shape)}, expected (1, {ACTION_DIM})"
            )
        return k
    raise CheckpointError(
        f"exported actor {str(path)!r} does not map a [1, 12 + 2 (k - 1)] observation (k = 1 ... "
        f"8 observed obstacles) to an action ({type(first).__name__}: {first})"
    ) from None


def _is_torchscript(path: Path) -> bool:
    """A ``torch.jit.save`` archive (a zip holding ``constants.pkl`` and ``code/``)."""
    import zipfile

    try:
        with zipfile.ZipFile(path) as archive:
            names = archive.namelist()
    except (zipfile.BadZipFile, OSError):
        return False
    return any(n.endswith("/constants.pkl") or n == "constants.pkl" for n in names)


def _load_file(
    path: Path, allow_unsafe: bool = False, deploy_mirror: Any = None, deploy_throttle: Any = None
) -> nn.Module:
    """A checkpoint or exported actor file -> policy module (``CheckpointError`` if neither).

    ``deploy_mirror`` (checkpoints only; ``None`` = as saved): deploy the trained actor with
    this mirror instead (``train.deploy_mirror``), e.g. ``obstacle_free`` for an older run.
    ``deploy_throttle`` (the same): with or without full throttle off obstacles, or the
    side-balanced one (``"balanced"``; ``train.deploy_throttle``).
    """
    path = resolve_policy_checkpoint(path)  # a file, or a run dir's best.pt (else final/last)

    def no_mirror() -> None:
        for key, value in (("deploy_mirror", deploy_mirror), ("deploy_throttle", deploy_throttle)):
            if value is not None:
                raise PolicyError(
                    f"{key}={value} applies to a checkpoint's actor, not to the "
                    f"exported module {str(path)!r}"
                )

    if path.suffix == ".pt2":
        no_mirror()
        from deepsea_rl.export import load_exported_actor

        try:
            module = load_exported_actor(path, allow_unsafe=allow_unsafe)
        except CheckpointError:
            raise
        except Exception as exc:
            raise CheckpointError(
                f"exported program {str(path)!r} could not be loaded ({type(exc).__name__}: "
                f"{str(exc).splitlines()[0][:200] if str(exc) else 'no detail'})"
            ) from None
        policy = _wrap_module(module)
        k = _check_module_io(policy, path)
        return _finish(
            policy,
            {"name": path.stem, "kind": "exported", "path": str(path), "observed_obstacles": k},
        )
    if path.suffix == ".ts" or _is_torchscript(path):
        no_mirror()
        try:  # TorchScript: code for the TorchScript interpreter, no Python unpickling
            module = torch.jit.load(str(path), map_location="cpu")
        except Exception as exc:
            raise CheckpointError(
                f"TorchScript actor {str(path)!r} could not be loaded ({type(exc).__name__}: "
                f"{str(exc).splitlines()[0][:200] if str(exc) else 'no detail'})"
            ) from None
        policy = _wrap_module(module)
        k = _check_module_io(policy, path)
        return _finish(
            policy,
            {"name": path.stem, "kind": "torchscript", "path": str(path), "observed_obstacles": k},
        )
    try:
        data = safe_load(path, map_location="cpu", allow_unsafe=allow_unsafe)
    except CheckpointError as err:
        raise CheckpointError(
            f"{err}; expected a deepsea_rl checkpoint, a .pt2 or a .ts exported actor"
        ) from None
    if isinstance(data, nn.Module):  # only reachable with allow_unsafe (a pickled module)
        no_mirror()
        policy = _wrap_module(data)
        k = _check_module_io(policy, path)
        return _finish(
            policy,
            {"name": path.stem, "kind": "exported", "path": str(path), "observed_obstacles": k},
        )
    if isinstance(data, dict) and ("actor" in data or "format" in data):
        try:  # validates format and actor_spec; deploy_mirror: the trained actor re-deployed
            actor = load_actor(
                path,
                allow_unsafe=allow_unsafe,
                deploy_mirror=deploy_mirror,
                deploy_throttle=deploy_throttle,
            )
        except CheckpointError:
            raise
        except ValueError as exc:  # a bad deploy_mirror / deploy_throttle value
            raise PolicyError(str(exc)) from None
        config = data.get("config")
        info = {
            "name": "checkpoint",
            "kind": "checkpoint",
            "path": str(path.resolve()),
            "format": FORMAT,
            "actor_spec": data.get("actor_spec"),
            "deploy_mirror": deploy_mirror,
            "deploy_throttle": deploy_throttle,
            "observed_obstacles": observed_obstacles_of(data["actor_spec"]["obs_dim"]),
            "config": _jsonable(config),
        }
        for key in ("episode", "episodes", "frames", "env_steps", "updates", "step"):
            if isinstance(data.get(key), (int, float)):
                info[key] = data[key]
        actor.run_facts = read_run_facts(data)  # n, training seed, ... (plain fields)
        actor.rowwise = True  # an MLP on the observation: evaluation may act on live rows only
        return _finish(actor, info)
    raise CheckpointError(
        f"checkpoint {str(path)!r} holds a {type(data).__name__}; expected a deepsea_rl "
        "checkpoint dict or an exported actor module"
    )


def _jsonable(obj: Any) -> Any:
    """Plain JSON-able copy (OmegaConf containers, tuples, tensors, paths -> basic types)."""
    if hasattr(obj, "_metadata"):
        from omegaconf import OmegaConf

        obj = OmegaConf.to_container(obj, resolve=False)
    if isinstance(obj, Mapping):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, torch.Tensor):
        return _jsonable(obj.tolist()) if obj.numel() <= 64 else f"<tensor {tuple(obj.shape)}>"
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if obj is None or isinstance(obj, (bool, int, float, str)):
        return obj
    return str(obj)


def load_policy(
    spec: str | Path | Mapping[str, Any] | nn.Module,
    env_config: Any = None,
    allow_unsafe: bool = False,
) -> nn.Module:
    """Build the policy a spec names (see the module docstring); in eval mode.

    ``env_config`` (the evaluation's :class:`~deepsea_rl.config.EnvConfig`) is handed to
    factories that take it (the classical baseline uses its robot/soil model).
    ``allow_unsafe=True`` (or ``allow_unsafe: true`` in a ``checkpoint`` mapping) loads files
    that need the full pickle loader (old-format checkpoints, pickled modules): **it runs any
    code the file holds**; use it only for files from a source you trust.

    Raises:
        PolicyError: unknown name, or the policy's factory failed (message names it).
        CheckpointError: a file that is missing, unreadable or incompatible (message names it).
    """
    if isinstance(spec, nn.Module):
        return _finish(spec, policy_info(spec))
    options: dict[str, Any] = {}
    if isinstance(spec, Mapping) or hasattr(spec, "_metadata"):
        if hasattr(spec, "_metadata"):
            from omegaconf import OmegaConf

            spec = OmegaConf.to_container(spec, resolve=False)
        # floats as given (_jsonable turns NaN / inf into None): an error must name the value
        options = {str(k): v if isinstance(v, float) else _jsonable(v) for k, v in spec.items()}
        name = options.pop("name", None)
        if name is None:
            raise PolicyError(f"policy spec {options} has no 'name'")
        if name == "checkpoint":
            path = options.get("path")
            if path in (None, ""):
                raise PolicyError(
                    "policy 'checkpoint' needs a file: pass checkpoint=PATH (or policy.path=PATH)"
                )
            unsafe = options.get("allow_unsafe", False)
            if not isinstance(unsafe, bool):
                raise PolicyError(f"allow_unsafe must be true or false, got {unsafe!r}")
            return _load_file(
                Path(str(path)),
                allow_unsafe=allow_unsafe or unsafe,
                deploy_mirror=options.get("deploy_mirror"),
                deploy_throttle=options.get("deploy_throttle"),
            )
        spec = name
    if isinstance(spec, Path):
        return _load_file(spec, allow_unsafe=allow_unsafe)
    if not isinstance(spec, str) or not spec:
        raise PolicyError(f"policy spec must be a name, a path or a mapping, got {spec!r}")
    if spec in _REGISTRY:
        factory = _REGISTRY[spec]
        try:
            params = inspect.signature(factory).parameters
        except (TypeError, ValueError):
            params = {}
        kwargs = {"env_config": env_config} if "env_config" in params else {}
        try:
            policy = factory(options, **kwargs)
        except (PolicyError, CheckpointError):
            raise
        except Exception as exc:
            raise PolicyError(
                f"policy {spec!r} could not be built from {options} ({type(exc).__name__}: {exc})"
            ) from None
        if not isinstance(policy, nn.Module):
            raise PolicyError(
                f"policy factory {spec!r} returned {type(policy).__name__}, not a module"
            )
        info = {"name": spec, "kind": "registered", "options": options}
        return _finish(policy, {**info, **getattr(policy, "policy_info", {})})
    path = Path(spec).expanduser()
    if path.exists() or "/" in spec or path.suffix in CHECKPOINT_SUFFIXES:
        return _load_file(path, allow_unsafe=allow_unsafe)
    raise PolicyError(
        f"unknown policy {spec!r}: not a registered name ({', '.join(sorted(_REGISTRY))}) "
        "and no such checkpoint file"
    )

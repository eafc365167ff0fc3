"""Checkpoint format shared by training (writer) and evaluation (reader).

A checkpoint is a ``torch.save`` dict with at least:

- ``format``: ``"deepsea_rl.checkpoint/1"``
- ``actor``: the actor's ``state_dict``
- ``actor_spec``: ``{"obs_dim": 12, "action_dim": 4, "hidden": [256, 256]}`` (``obs_dim``
  12 + 2 (k - 1) for an actor trained with ``env.observed_obstacles = k``)
- ``config``: the resolved run configuration (plain dict)

:func:`actor_payload` also writes ``run``: the facts a reader needs about the training run as
plain fields (:func:`run_facts`: ``nstep``, ``seed``, ``scenario``, ``gamma``,
``timeout_is_terminal``, ``tie_sides``); :func:`read_run_facts` returns them for older files
too (from their ``config``).

Training (:mod:`deepsea_rl.training`) adds top-level ``frames``, ``updates``, ``episodes`` (ints)
and, in a full (resumable) checkpoint, ``training``: a dict with

- ``loss``: the TD3 loss ``state_dict`` (actor, twin critics, target actor, target critics);
- ``actor_optimizer`` / ``critic_optimizer``: Adam ``state_dict``s;
- ``exploration``: the exploration-noise module ``state_dict`` (its env-step counter);
- ``counters``: ``frames``, ``updates``, ``episodes``, ``batches``, ``update_debt``,
  ``train_seconds``;
- ``rng``: ``torch`` (CPU generator state), ``env`` (the env's ``torch.Generator``), ``buffer``
  (the replay sampler's generator), ``cuda`` (when used);
- ``replay_buffer``: the replay buffer's ``state_dict`` (storage included) or ``None``;
- ``episodes``: completed-episode summaries (dict of 1-D tensors);
- ``critic_spec``: ``{"hidden": [...]}``.

:func:`load_actor` only needs the four required keys, so evaluation reads any of them.
:func:`save_checkpoint` writes atomically; :func:`resolve_checkpoint_path` accepts a file or a
run directory; :func:`load_training_checkpoint` also checks the ``training`` part.

Safety: a checkpoint holds only tensors, plain containers (dict, list, tuple), numbers, strings
and ``None`` (:func:`save_checkpoint` refuses anything else), and every reader loads it with
``torch.load(..., weights_only=True)``: a file whose pickle names any other Python global (a
pickled object, or code to run) is refused with a :class:`CheckpointError` naming the file and
the global, before anything in it runs. ``allow_unsafe=True`` (``allow_unsafe=true`` on the
``train.py`` / ``evaluate.py`` command line, ``--allow-unsafe`` for ``python -m
deepsea_rl.export``) is the one opt-in to the full pickle loader, for old-format checkpoints or
whole-module pickles from a source you trust: **it runs any code the file holds.**

Crash safety: :func:`save_checkpoint` writes a temp file, fsyncs it and ``os.replace``-s it over
the target, so a reader never sees a half-written file; with ``keep_previous=True`` the file it
replaces stays as ``<name>.prev.pt`` (training keeps ``last.prev.pt``), and
:func:`load_training_checkpoint` falls back to that one, with a warning naming both, when the
newer file is truncated or empty.
"""

from __future__ import annotations

import collections
import os
import pickle
import re
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch
from tensordict.nn import TensorDictModule

from deepsea_rl.agent import make_actor, mirror_actor, throttle_actor, unmirror_actor
from deepsea_rl.observation import observed_obstacles_of
from deepsea_rl.td3_parts import check_throttle_mode
from deepsea_rl.train_config import (
    BALANCE_BEARING,
    check_bearing_band,
    is_mirror_mode,
    is_throttle_mode,
)

__all__ = [
    "FORMAT",
    "TRAINING_KEYS",
    "CheckpointError",
    "CorruptCheckpointError",
    "actor_payload",
    "check_config_compatible",
    "load_actor",
    "load_checkpoint",
    "load_training_checkpoint",
    "previous_checkpoint_path",
    "read_run_facts",
    "resolve_checkpoint_path",
    "resolve_policy_checkpoint",
    "run_facts",
    "safe_load",
    "save_checkpoint",
]

FORMAT = "deepsea_rl.checkpoint/1"
REQUIRED = ("format", "actor", "actor_spec", "config")
#: Keys of ``checkpoint["training"]`` that resuming needs.
TRAINING_KEYS = (
    "loss",
    "actor_optimizer",
    "critic_optimizer",
    "exploration",
    "counters",
    "rng",
    "replay_buffer",
    "episodes",
)
#: Checkpoint names looked for inside a run directory, newest wins.
RUN_DIR_CANDIDATES = (
    "checkpoints/final.pt",
    "checkpoints/last.pt",
    "final.pt",
    "last.pt",
    "checkpoints/last.prev.pt",
)
#: Leaf types a checkpoint may hold (all load under ``weights_only=True``).
PLAIN_LEAVES = (torch.Tensor, int, float, bool, str, bytes, type(None), torch.dtype, torch.device)


class CheckpointError(ValueError):
    """A checkpoint file is missing, unreadable, of another format, unsafe or incompatible."""


class CorruptCheckpointError(CheckpointError):
    """A checkpoint file is empty, truncated or otherwise not a readable ``torch.save`` file."""


#: Phrases of the ``weights_only`` unpickler that mean "a Python object / call", not corruption.
_UNSAFE_PHRASES = ("Unsupported global", "unrecognized function", "unsupported class", "Can only")


def _unsafe_globals(path: Path, exc: Exception) -> str | None:
    """The Python globals a refused pickle names (``builtins.exec``); ``None``: corrupt file."""
    found: list[str] = []
    try:
        found = list(torch.serialization.get_unsafe_globals_in_checkpoint(str(path)))
    except Exception:  # legacy (non-zip) or corrupt files; fall back to the loader's message
        pass
    msg = str(exc)
    if not found:
        found = re.findall(r"GLOBAL (\S+) was not an allowed global", msg)
    if found:
        return ", ".join(found)
    if any(p in msg for p in _UNSAFE_PHRASES):
        line = next((x for x in msg.splitlines() if any(p in x for p in _UNSAFE_PHRASES)), "")
        return line.strip().removeprefix("WeightsUnpickler error:").strip()[:200]
    return None


def _detail(exc: BaseException) -> str:
    """One short line of an exception's message (the weights_only unpickler's own reason)."""
    lines = [x.strip() for x in str(exc).splitlines() if x.strip()]
    for i, x in enumerate(lines):
        if x.endswith("WeightsUnpickler error:") and i + 1 < len(lines):
            return lines[i + 1][:200]
    if not lines:
        return "the file ends early" if isinstance(exc, EOFError) else "no detail"
    return lines[0].split(". ")[0][:200]


def safe_load(
    path: str | Path, map_location: str | torch.device = "cpu", allow_unsafe: bool = False
) -> Any:
    """``torch.load(path, weights_only=True)``; :class:`CheckpointError` naming what is wrong.

    Raises :class:`CorruptCheckpointError` for an empty or unreadable file and
    :class:`CheckpointError` for a pickle that needs more than tensors and plain containers
    (naming the global it refers to). ``allow_unsafe=True`` loads such a pickle with the full
    pickle loader instead (**runs any code the file holds**; for trusted old-format files only).
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint {str(path)!r} does not exist or is not a file")
    if path.stat().st_size == 0:
        raise CorruptCheckpointError(
            f"checkpoint {str(path)!r} is empty (0 bytes): an interrupted write or copy"
        )
    try:
        return torch.load(path, map_location=map_location, weights_only=True)
    except pickle.UnpicklingError as exc:
        unsafe = _unsafe_globals(path, exc)
        if unsafe is None:
            raise CorruptCheckpointError(
                f"checkpoint {str(path)!r} could not be read (UnpicklingError: {_detail(exc)}); "
                "truncated, or not a deepsea_rl checkpoint?"
            ) from None
        if not allow_unsafe:
            raise CheckpointError(
                f"checkpoint {str(path)!r} holds pickled Python objects ({unsafe}) that safe "
                "loading refuses: not a plain deepsea_rl checkpoint; if it is an old-format "
                "checkpoint from a source you trust, pass allow_unsafe=true (UNSAFE: runs any "
                "code the file holds)"
            ) from None
    except Exception as exc:  # torch raises many types for corrupt / truncated files
        if "TorchScript archive" in str(exc):
            raise CheckpointError(
                f"checkpoint {str(path)!r} is a TorchScript archive, not a deepsea_rl "
                "checkpoint (evaluate it as a policy: evaluate.py checkpoint=FILE)"
            ) from None
        raise CorruptCheckpointError(
            f"checkpoint {str(path)!r} could not be read ({type(exc).__name__}: "
            f"{_detail(exc)}); truncated, or not a deepsea_rl checkpoint?"
        ) from None
    warnings.warn(
        f"allow_unsafe: loading {str(path)!r} with the full pickle loader (runs any code it holds)",
        stacklevel=2,
    )
    try:  # the documented opt-in (allow_unsafe=true), the only full-pickle load in the package
        return torch.load(path, map_location=map_location, weights_only=False)
    except Exception as exc:
        raise CheckpointError(
            f"checkpoint {str(path)!r} could not be read even with allow_unsafe "
            f"({type(exc).__name__}: {_detail(exc)})"
        ) from None


def _check_plain(obj: Any, where: str) -> None:
    """Raise ``ValueError`` naming the first entry of ``obj`` that is no plain checkpoint value."""
    if isinstance(obj, PLAIN_LEAVES) or type(obj) is torch.Size:
        return
    if type(obj) in (dict, collections.OrderedDict):
        for k, v in obj.items():
            if not isinstance(k, (str, int)):
                raise ValueError(
                    f"checkpoint entry {where or '<root>'!r} has a {type(k).__name__} key {k!r}; "
                    "only str / int keys are stored"
                )
            _check_plain(v, f"{where}.{k}" if where else str(k))
        return
    if type(obj) in (list, tuple):
        for i, v in enumerate(obj):
            _check_plain(v, f"{where}[{i}]")
        return
    raise ValueError(
        f"checkpoint entry {where or '<root>'!r} is a {type(obj).__module__}."
        f"{type(obj).__qualname__}; checkpoints store only tensors, dict/list/tuple, numbers, "
        "strings and None (convert it, e.g. OmegaConf.to_container or .state_dict())"
    )


def _section(config: Any, name: str) -> Mapping[str, Any]:
    value = config.get(name) if isinstance(config, Mapping) else None
    return value if isinstance(value, Mapping) else {}


def _typed(value: Any, kind: type | tuple[type, ...]) -> Any:
    """``value`` if it is a ``kind`` (a bool never counts as a number), else ``None``."""
    if isinstance(value, bool) and bool not in (kind if isinstance(kind, tuple) else (kind,)):
        return None
    return value if isinstance(value, kind) else None


def run_facts(config: Mapping[str, Any]) -> dict[str, Any]:
    """The run facts of a training config, as plain fields (``None`` where missing).

    ``{"nstep": int | None, "seed": int | None, "scenario": str | None, "gamma": float | None,
    "timeout_is_terminal": bool | None, "tie_sides": bool, "mirror": bool}`` read from
    ``algo.nstep``, ``seed``, ``env.scenario``, ``algo.gamma``, ``env.timeout_is_terminal``,
    ``algo.actor_tie_sides`` and ``algo.actor_mirror`` (``False`` when absent). A value of the
    wrong type counts as missing.
    """
    algo, env = _section(config, "algo"), _section(config, "env")
    seed = config.get("seed") if isinstance(config, Mapping) else None
    gamma = _typed(algo.get("gamma"), (int, float))
    return {
        "nstep": _typed(algo.get("nstep"), int),
        "seed": _typed(seed, int),
        "scenario": _typed(env.get("scenario"), str),
        "gamma": None if gamma is None else float(gamma),
        "timeout_is_terminal": _typed(env.get("timeout_is_terminal"), bool),
        "tie_sides": algo.get("actor_tie_sides", False) is True,
        "mirror": _mirror_fact(algo.get("actor_mirror", False)),
    }


def _mirror_fact(value: Any) -> bool | str:
    """``algo.actor_mirror`` as a run fact: ``True``, ``"obstacle_free"`` or ``False``."""
    return value if is_mirror_mode(value) else False


def read_run_facts(data: Mapping[str, Any]) -> dict[str, Any]:
    """The run facts of a loaded checkpoint dict: its ``run`` entry (written by
    :func:`actor_payload`), or :func:`run_facts` of its ``config`` for files older than it."""
    run = data.get("run")
    if isinstance(run, Mapping):
        return dict(run)
    return run_facts(data.get("config", {}))


def actor_payload(
    actor: TensorDictModule,
    hidden: list[int] | tuple[int, ...],
    config: dict,
    obs_dim: int = 12,
    action_dim: int = 4,
    tie_sides: bool = False,
    mirror: bool | str = False,
    throttle: bool | str = False,
    balance_bearing: tuple[float, float] | list[float] = BALANCE_BEARING,
) -> dict[str, Any]:
    """The minimal checkpoint dict for ``actor`` (extend it with training state).

    Holds the four required keys and ``run`` (:func:`run_facts` of ``config``). ``throttle``
    (``train.deploy_throttle``: false, true or ``"balanced"``): ``actor`` is the unthrottled
    actor and loading it adds :func:`~deepsea_rl.agent.throttle_actor`; ``"balanced"`` also
    stores ``balance_bearing`` (``train.deploy_balance_bearing``, rad).
    """
    spec = {"obs_dim": obs_dim, "action_dim": action_dim, "hidden": list(hidden)}
    if tie_sides:  # absent = False: older checkpoints stay valid
        spec["tie_sides"] = True
    if mirror:
        spec["mirror"] = mirror
    if check_throttle_mode(throttle):
        spec["throttle"] = throttle
    if throttle == "balanced":
        spec["balance_bearing"] = list(check_bearing_band(balance_bearing))
    return {
        "format": FORMAT,
        "actor": {k: v.detach().cpu() for k, v in actor.state_dict().items()},
        "actor_spec": spec,
        "config": config,
        "run": run_facts(config),
    }


def load_checkpoint(
    path: str | Path, map_location: str | torch.device = "cpu", allow_unsafe: bool = False
) -> dict[str, Any]:
    """Load (``weights_only=True``, see :func:`safe_load`) and validate a checkpoint dict."""
    path = Path(path)
    data = safe_load(path, map_location, allow_unsafe=allow_unsafe)
    if not isinstance(data, dict):
        raise CheckpointError(
            f"checkpoint {str(path)!r} holds a {type(data).__name__}, "
            "not a deepsea_rl checkpoint dict"
        )
    missing = [k for k in REQUIRED if k not in data]
    if missing:
        raise CheckpointError(
            f"checkpoint {str(path)!r} lacks {missing}; not a deepsea_rl checkpoint"
        )
    if data["format"] != FORMAT:
        raise CheckpointError(
            f"checkpoint {str(path)!r} has format {data['format']!r}, expected {FORMAT!r}"
        )
    return data


def load_actor(
    path: str | Path,
    map_location: str | torch.device = "cpu",
    allow_unsafe: bool = False,
    deploy_mirror: bool | str | None = None,
    deploy_throttle: bool | str | None = None,
) -> TensorDictModule:
    """Rebuild the deterministic actor of a checkpoint (``observation -> action``), in eval mode.

    ``deploy_mirror`` (``None`` = as saved): the trained actor deployed with this mirror instead
    (``train.deploy_mirror``: ``False``, ``True`` or ``"obstacle_free"``); refused for an actor
    trained with ``algo.actor_mirror``, whose inner network is no policy of its own.
    ``deploy_throttle`` (``None`` = as saved): with (``True``), without (``False``) full throttle
    off obstacles or with the side-balanced one (``"balanced"``, the file's
    ``actor_spec.balance_bearing`` if it has one, else
    :data:`~deepsea_rl.train_config.BALANCE_BEARING`) (``train.deploy_throttle``).
    """
    if deploy_mirror is not None and not is_mirror_mode(deploy_mirror):
        raise ValueError(
            f"deploy_mirror must be false, true or obstacle_free, got {deploy_mirror!r}"
        )
    if deploy_throttle is not None and not is_throttle_mode(deploy_throttle):
        raise ValueError(
            f"deploy_throttle must be null, true, false or balanced, got {deploy_throttle!r}"
        )
    data = load_checkpoint(path, map_location, allow_unsafe=allow_unsafe)
    actor = _actor_of(data, path)  # unthrottled
    if deploy_throttle is None:
        deploy_throttle = data["actor_spec"].get("throttle", False)
    bearing = data["actor_spec"].get("balance_bearing", BALANCE_BEARING)

    def deployed(a: TensorDictModule) -> TensorDictModule:
        return throttle_actor(a, deploy_throttle, bearing).eval()

    if deploy_mirror is None:
        return deployed(actor)
    trained = _section(data.get("config", {}), "algo").get("actor_mirror", False)
    if trained:
        raise CheckpointError(
            f"deploy_mirror={deploy_mirror} needs an actor trained without a mirror; "
            f"{str(path)!r} was trained with algo.actor_mirror={trained}"
        )
    saved = data["actor_spec"].get("mirror", False)  # a mirror added at deployment, or none
    return deployed(mirror_actor(unmirror_actor(actor, saved), deploy_mirror))


def _actor_of(data: Mapping[str, Any], path: str | Path) -> TensorDictModule:
    """The actor of a loaded checkpoint dict as the file holds it (``path``: for messages),
    without the throttle of ``actor_spec.throttle`` (that field is checked; callers add it)."""
    spec = data["actor_spec"]
    if not isinstance(spec, dict):
        raise CheckpointError(f"checkpoint {str(path)!r} actor_spec {spec!r} is no mapping")
    hidden = spec.get("hidden")
    if not isinstance(hidden, (list, tuple)) or not all(
        isinstance(h, int) and not isinstance(h, bool) and h >= 1 for h in hidden
    ):
        raise CheckpointError(
            f"checkpoint {str(path)!r} actor_spec.hidden={hidden!r} is no list of layer widths"
        )
    try:
        observed_obstacles_of(spec.get("obs_dim"))
    except ValueError:
        ok = False
    else:
        ok = spec.get("action_dim") == 4
    if not ok:
        raise CheckpointError(
            f"checkpoint {str(path)!r} actor has obs_dim={spec.get('obs_dim')} "
            f"action_dim={spec.get('action_dim')}; this env needs 12 (or 12 + 2 (k - 1) with "
            "env.observed_obstacles=k) and 4"
        )
    tie = spec.get("tie_sides", False)
    if not isinstance(tie, bool):
        raise CheckpointError(f"checkpoint {str(path)!r} actor_spec.tie_sides={tie!r} is no bool")
    mirror = spec.get("mirror", False)
    if not is_mirror_mode(mirror):
        raise CheckpointError(
            f"checkpoint {str(path)!r} actor_spec.mirror={mirror!r} is not true, false or "
            "'obstacle_free'"
        )
    throttled = spec.get("throttle", False)
    if not is_throttle_mode(throttled):
        raise CheckpointError(
            f"checkpoint {str(path)!r} actor_spec.throttle={throttled!r} is not true, false or "
            "'balanced'"
        )
    if "balance_bearing" in spec:
        try:
            check_bearing_band(spec["balance_bearing"])
        except ValueError:
            raise CheckpointError(
                f"checkpoint {str(path)!r} actor_spec.balance_bearing="
                f"{spec['balance_bearing']!r} is no [lo, hi] with 0 <= lo < hi (rad)"
            ) from None
    actor = make_actor(
        spec["obs_dim"], spec["action_dim"], tuple(spec["hidden"]), tie_sides=tie, mirror=mirror
    )
    try:
        actor.load_state_dict(data["actor"])
    except (RuntimeError, TypeError, AttributeError) as exc:
        detail = " ".join(str(exc).split())[:300]  # torch's message spans lines
        raise CheckpointError(
            f"checkpoint {str(path)!r} actor weights do not match its actor_spec {spec}: {detail}"
        ) from None
    return actor.eval()


def previous_checkpoint_path(path: str | Path) -> Path:
    """Where :func:`save_checkpoint` keeps the replaced file: ``last.pt`` -> ``last.prev.pt``."""
    path = Path(path)
    return path.with_name(f"{path.stem}.prev{path.suffix}")


def _remove_stale_temps(path: Path) -> None:
    """Delete temp files of earlier writers of ``path`` that died (e.g. SIGKILL mid-write)."""
    for tmp in path.parent.glob(f".{path.name}.tmp*"):
        pid = tmp.name.rsplit(".tmp", 1)[-1]
        if pid.isdigit() and int(pid) != os.getpid():
            try:
                os.kill(int(pid), 0)
            except ProcessLookupError:
                tmp.unlink(missing_ok=True)
            except OSError:  # alive under another user: not ours to remove
                pass


def _fsync_dir(directory: Path) -> None:
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:  # e.g. platforms without directory fds
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def save_checkpoint(
    payload: Mapping[str, Any], path: str | Path, keep_previous: bool = False
) -> Path:
    """``torch.save`` ``payload`` to ``path`` atomically; returns the path.

    The payload must hold only tensors, plain containers, numbers and strings (``ValueError``
    naming the first other entry). It is written to a temp file in the same directory, fsynced,
    then ``os.replace``-d over ``path`` (and the directory fsynced): a crash at any moment leaves
    either the old or the new complete file. With ``keep_previous`` the replaced file is first
    renamed to :func:`previous_checkpoint_path` (``last.prev.pt``; two separate files, never
    hard links); a crash between the two renames leaves only that one, which
    :func:`resolve_checkpoint_path` and :func:`load_training_checkpoint` then use.
    """
    path = Path(path)
    missing = [k for k in REQUIRED if k not in payload]
    if missing:
        raise ValueError(f"checkpoint payload lacks {missing}")
    payload = dict(payload)
    _check_plain(payload, "")
    path.parent.mkdir(parents=True, exist_ok=True)
    _remove_stale_temps(path)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    try:
        with open(tmp, "wb") as f:
            torch.save(payload, f)
            f.flush()
            os.fsync(f.fileno())
        if keep_previous and path.is_file():
            # until the next line, only <name>.prev.pt exists (complete): readers fall back to it
            os.replace(path, previous_checkpoint_path(path))
        os.replace(tmp, path)
        _fsync_dir(path.parent)
    finally:
        if tmp.exists():
            tmp.unlink()
    return path


def resolve_checkpoint_path(path: str | Path) -> Path:
    """A checkpoint file, or the newest of ``checkpoints/{final,last}.pt`` in a run directory.

    (``checkpoints/last.prev.pt`` counts too; being older, it only wins when the others are gone.)
    """
    path = Path(path).expanduser()
    if path.is_file():
        return path
    if path.is_dir():
        found = [path / c for c in RUN_DIR_CANDIDATES if (path / c).is_file()]
        if not found:
            raise CheckpointError(
                f"run directory {str(path)!r} holds no checkpoint (looked for "
                f"{', '.join(RUN_DIR_CANDIDATES)})"
            )
        return max(found, key=lambda p: p.stat().st_mtime_ns)
    raise CheckpointError(f"checkpoint {str(path)!r} does not exist (neither a file nor a run dir)")


#: What a run directory's policy is, for evaluation and export: the best validated actor first.
POLICY_CANDIDATE = "checkpoints/best.pt"


def resolve_policy_checkpoint(path: str | Path) -> Path:
    """The checkpoint a *policy* spec means: a file as given; in a run directory
    ``checkpoints/best.pt`` (the best validation score, see :mod:`deepsea_rl.validation`) when
    it exists, else :func:`resolve_checkpoint_path`'s newest ``final``/``last``. (Resuming
    training always takes the newest full checkpoint instead.)"""
    p = Path(path).expanduser()
    if p.is_dir() and (p / POLICY_CANDIDATE).is_file():
        return p / POLICY_CANDIDATE
    return resolve_checkpoint_path(p)


def load_training_checkpoint(
    path: str | Path, map_location: str | torch.device = "cpu", allow_unsafe: bool = False
) -> tuple[Path, dict[str, Any]]:
    """``(file, data)`` of a resumable checkpoint (file or run dir); ``CheckpointError`` if not.

    If the file is empty, truncated (:class:`CorruptCheckpointError`) or missing, and the
    previous complete checkpoint kept by ``save_checkpoint(..., keep_previous=True)``
    (``last.prev.pt``) exists, that one is used instead, with a warning naming both; ``file`` is
    the one used.
    """
    given = Path(path).expanduser()
    prev = previous_checkpoint_path(given)
    if given.suffix == ".pt" and not given.exists() and prev.is_file():
        # a crash between save_checkpoint's two renames leaves only <name>.prev.pt
        warnings.warn(
            f"checkpoint {str(given)!r} does not exist; resuming from the previous complete "
            f"checkpoint {str(prev)!r} instead",
            stacklevel=2,
        )
        given = prev
    file = resolve_checkpoint_path(given)
    if given.is_dir() and file.name.endswith(".prev.pt"):
        warnings.warn(
            f"run directory {str(given)!r} holds no last.pt or final.pt; resuming from the "
            f"previous complete checkpoint {str(file)!r}",
            stacklevel=2,
        )
    try:
        data = load_checkpoint(file, map_location, allow_unsafe=allow_unsafe)
    except CorruptCheckpointError as err:
        prev = previous_checkpoint_path(file)
        if file.name.endswith(".prev.pt") or not prev.is_file():
            raise
        try:
            data = load_checkpoint(prev, map_location, allow_unsafe=allow_unsafe)
        except CheckpointError as prev_err:
            raise CheckpointError(
                f"{err}; the previous checkpoint failed too: {prev_err}"
            ) from None
        warnings.warn(
            f"{err}; resuming from the previous complete checkpoint {str(prev)!r} instead",
            stacklevel=2,
        )
        file = prev
    training = data.get("training")
    if not isinstance(training, dict):
        raise CheckpointError(
            f"checkpoint {str(file)!r} holds only an actor (no training state); it can be "
            "evaluated but not resumed"
        )
    missing = [k for k in TRAINING_KEYS if k not in training]
    if missing:
        raise CheckpointError(
            f"checkpoint {str(file)!r} training state lacks {missing}; cannot resume from it"
        )
    return file, data


def _flat(config: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(config, Mapping):
        out: dict[str, Any] = {}
        for k, v in config.items():
            out.update(_flat(v, f"{prefix}{k}."))
        return out
    if isinstance(config, (list, tuple)):
        return {prefix[:-1]: list(config)}
    return {prefix[:-1]: config}


def check_config_compatible(
    saved: Mapping[str, Any], current: Mapping[str, Any], keys: tuple[str, ...], path: str | Path
) -> None:
    """Raise :class:`CheckpointError` listing every dotted key in ``keys`` that differs.

    ``saved`` / ``current`` are plain nested config dicts; a key missing from one side counts as
    a difference.
    """
    a, b = _flat(saved), _flat(current)
    diffs = []
    for key in keys:
        sub_a = {k: v for k, v in a.items() if k == key or k.startswith(key + ".")}
        sub_b = {k: v for k, v in b.items() if k == key or k.startswith(key + ".")}
        for k in sorted(set(sub_a) | set(sub_b)):
            if sub_a.get(k, "<missing>") != sub_b.get(k, "<missing>"):
                diffs.append(
                    f"{k}: checkpoint {sub_a.get(k, '<missing>')!r} != config "
                    f"{sub_b.get(k, '<missing>')!r}"
                )
    if diffs:
        raise CheckpointError(
            f"checkpoint {str(path)!r} does not match this run's config ("
            + "; ".join(diffs)
            + "); resume with the same overrides as the original run"
        )

"""Checkpoints: plain data, loaded without running code, written atomically beside the previous one.

**What a checkpoint holds.** A dict of tensors, plain containers (dict, list, tuple), numbers,
strings and ``None``; nothing that unpickles into a class. :func:`load_checkpoint` reads it with
``torch.load(..., weights_only=True)``, so a file from anyone can be opened safely: a file that
names any other Python object is refused before a line of it runs. :func:`save_checkpoint` checks
the same rule on the way out (:func:`check_plain`), so a state that could not be read back safely
is never written. The parts written by ``marl-manip train``:

==================  =======================================================================
``format``          :data:`CHECKPOINT_FORMAT`
``config``          the run's :class:`~marl_manip.trainers.config.TrainConfig` as a dict
``counters``        frames, episodes, updates, batches
``loss``            the loss module's ``state_dict``: online and target networks
``policy``          the acting policy's ``state_dict`` (its network and exploration state)
``optimizer``       the optimiser's ``state_dict``
``rng``             Python's, NumPy's and torch's global generators (:func:`rng_state`)
``eval_env``        the evaluation env's episode state
``collection``      the sync collector's episodes in progress (:func:`collection_state`)
``replay``          the replay buffer's written rows, cursor and sampler state
==================  =======================================================================

``marl-manip export`` writes the first five alone, the online and target networks only under
``loss`` (:func:`~marl_manip.trainers.evaluate.export_policy`): what it takes to rebuild and run
the policy, or to start another run from it (``init_from``), without the replay.

**Checkpoints of an earlier format** held NumPy's generator state as an array and the collector's
observations as a ``TensorDict``, both pickled objects. :func:`load_checkpoint` still reads those,
and those alone: it allows exactly the constructors in :data:`LEGACY_GLOBALS` (NumPy's array and
dtype, TensorDict's), still without running any other code, converts the state to the current
format and warns once (:class:`LegacyCheckpointWarning`); ``marl-manip convert-checkpoint PATH``
rewrites the file (:func:`convert_checkpoint`).

**Atomic writes.** ``save_checkpoint`` writes to a temporary file in the same folder, fsyncs it,
moves the current checkpoint to ``checkpoint.prev.pt`` and renames the new file over
``checkpoint.pt``. A reader therefore finds complete files only, whatever kills the writer
(SIGKILL, power loss after the rename's fsync), and always the previous good checkpoint as well.
:func:`load_resume_checkpoint` reads the latest; if that one is corrupt or truncated (a disk that
filled up, a copy cut short), it warns in one line (:class:`CheckpointFallbackWarning`) and returns
the previous one. The replay buffer, when included, is stored in the same file so the two can never
disagree.
"""

from __future__ import annotations

import dataclasses
import os
import pickle
import random
import tempfile
import warnings
from collections import OrderedDict
from collections.abc import Iterable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.objectives import HardUpdate

from marl_manip.collectors import load_replay_state, replay_state

if TYPE_CHECKING:
    from marl_manip.trainers.train import TrainingJob

__all__ = [
    "CHECKPOINT_FORMAT",
    "CHECKPOINT_NAME",
    "CHECKPOINT_PARTS",
    "LEGACY_GLOBALS",
    "PREVIOUS_CHECKPOINT_NAME",
    "RESUME_PARTS",
    "CheckpointError",
    "CheckpointFallbackWarning",
    "LegacyCheckpointWarning",
    "check_plain",
    "collection_state",
    "convert_checkpoint",
    "load_checkpoint",
    "load_resume_checkpoint",
    "previous_path",
    "remove_partial_writes",
    "restore_collection",
    "restore_learner",
    "rng_state",
    "save_checkpoint",
    "save_run",
    "set_rng_state",
]

CHECKPOINT_NAME = "checkpoint.pt"
PREVIOUS_CHECKPOINT_NAME = "checkpoint.prev.pt"
CHECKPOINT_FORMAT = 2  # plain data only; files without a "format" entry are the pickled format 1
CHECKPOINT_PARTS = ("config", "counters", "loss", "policy")  # every checkpoint and exported policy
RESUME_PARTS = (*CHECKPOINT_PARTS, "optimizer", "rng")  # what a resumed run needs besides
# The only objects a format-1 checkpoint pickled: a NumPy uint32 array (the generator's legacy
# state) and TensorDicts (the collector's observations). Each rebuilds data from data, nothing else.
LEGACY_GLOBALS = (
    "numpy._core.multiarray._reconstruct",
    "numpy.core.multiarray._reconstruct",
    "numpy.ndarray",
    "numpy.dtype",
    "numpy.dtypes.UInt32DType",
    "tensordict._td.TensorDict",
    "tensordict._reductions._make_td",
)
_PLAIN_SCALARS = (bool, int, float, complex, str, bytes, type(None), torch.dtype, torch.device)


class CheckpointError(ValueError):
    """A checkpoint file exists but cannot be read (corrupt, truncated, unsafe, incomplete)."""


class CheckpointFallbackWarning(UserWarning):
    """The latest checkpoint could not be read; the run continues from the previous one."""


class LegacyCheckpointWarning(UserWarning):
    """A checkpoint of the earlier, pickled format was converted on load."""


def check_plain(state: Any, where: str = "state") -> None:
    """Raise ``TypeError`` naming the first entry of ``state`` that a weights-only load refuses
    (anything but tensors, dict/list/tuple, numbers, strings, ``None``, dtypes and devices)."""
    if isinstance(state, torch.Tensor):
        if type(state) not in (torch.Tensor, torch.nn.Parameter):
            raise TypeError(f"{where} is a {type(state).__name__}; expected a plain torch.Tensor")
    elif type(state) in (dict, OrderedDict):
        for key, value in state.items():
            if not isinstance(key, (str, int)):
                raise TypeError(f"{where} has a key of type {type(key).__name__}; expected str/int")
            check_plain(value, f"{where}[{key!r}]")
    elif type(state) in (list, tuple):
        for i, value in enumerate(state):
            check_plain(value, f"{where}[{i}]")
    elif type(state) not in _PLAIN_SCALARS and not isinstance(state, torch.Size):
        raise TypeError(
            f"{where} is a {type(state).__module__}.{type(state).__qualname__}; a checkpoint holds "
            "only tensors, dict/list/tuple, numbers, strings and None"
        )


def previous_path(path: str | Path) -> Path:
    """Where :func:`save_checkpoint` keeps the checkpoint that ``path`` replaced."""
    path = Path(path)
    if path.name == CHECKPOINT_NAME:
        return path.with_name(PREVIOUS_CHECKPOINT_NAME)
    return path.with_name(f"{path.stem}.prev{path.suffix}")


def save_checkpoint(state: dict[str, Any], path: str | Path, *, keep_previous: bool = True) -> Path:
    """Write ``state`` (plain data, :func:`check_plain`) to ``path`` atomically (temp file + fsync +
    ``os.replace``), stamped with :data:`CHECKPOINT_FORMAT`. With ``keep_previous`` (default) the
    file it replaces becomes :func:`previous_path` ``(path)``.

    Raises:
        TypeError: ``state`` holds something a weights-only load would refuse (nothing is written).
    """
    path = Path(path)
    state = {**state, "format": CHECKPOINT_FORMAT}
    check_plain(state)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            torch.save(state, f)
            f.flush()
            os.fsync(f.fileno())
        if keep_previous and path.is_file():  # killed between the renames: the previous is left
            os.replace(path, previous_path(path))
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    dir_fd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(dir_fd)  # make the renames themselves durable
    finally:
        os.close(dir_fd)
    return path


def remove_partial_writes(run_dir: str | Path) -> None:
    """Delete the temporary files of :func:`save_checkpoint` writes that were killed before their
    rename (the checkpoint they would have replaced stands)."""
    for partial in Path(run_dir).glob(f".{CHECKPOINT_NAME}.*.tmp"):
        partial.unlink()


def load_checkpoint(path: str | Path, parts: Iterable[str] = CHECKPOINT_PARTS) -> dict[str, Any]:
    """Load a checkpoint written by :func:`save_checkpoint` (on the CPU, weights only: no code in
    the file runs). A checkpoint of the earlier pickled format is converted (module doc), its
    per-agent network weights of the ``MultiAgentMLP``-based AgentMLP renamed
    (:func:`~marl_manip.modules.agent_mlp.convert_legacy_state_dict`).

    Args:
        path: the checkpoint file.
        parts: the entries the caller needs (default :data:`CHECKPOINT_PARTS`); a file without one
            of them is refused.

    Raises:
        FileNotFoundError: no file at ``path``.
        CheckpointError: the file is corrupt or truncated, names Python objects a weights-only
            load refuses, was written by a newer format, or lacks one of ``parts``.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no checkpoint at {str(path)!r}")
    state = _read(path)
    if not isinstance(state, dict) or "counters" not in state:
        raise CheckpointError(
            f"{str(path)!r} is not a marl-manip checkpoint (expected a dict with 'counters', got "
            f"{type(state).__name__}); expected a checkpoint written by marl-manip train"
        )
    version = state.get("format", 1)
    if version == 1:
        state = _from_format_1(state)
    elif version != CHECKPOINT_FORMAT:
        raise CheckpointError(
            f"checkpoint {str(path)!r} has format {version!r}; this marl-manip reads formats 1 "
            f"and {CHECKPOINT_FORMAT} (written by a newer version?)"
        )
    for part in parts:
        if part not in state:
            raise CheckpointError(
                f"no {part!r} in {str(path)!r}; expected a checkpoint written by marl-manip train"
            )
    return state


def _current_network_names(value: Any) -> Any:
    """``value`` with the AgentMLP parameters of every state_dict nested in it (the loss's, the
    policy's, the collector's copy of the policy) renamed from the ``MultiAgentMLP`` layout."""
    # imported here: the networks' package is not needed to read or write a checkpoint
    from marl_manip.modules.agent_mlp import convert_legacy_state_dict

    if not isinstance(value, dict):
        return value
    inner = {k: _current_network_names(v) for k, v in value.items()}
    converted = convert_legacy_state_dict(inner)
    if list(converted) == list(value) and all(converted[k] is value[k] for k in value):
        return value  # nothing renamed: the same object (a state_dict keeps its _metadata)
    renamed = type(value)(converted)
    if hasattr(value, "_metadata"):
        renamed._metadata = value._metadata
    return renamed


def _read(path: Path) -> Any:
    """``torch.load`` with ``weights_only=True``; a format-1 file with :data:`LEGACY_GLOBALS`."""
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as err:
        unsafe = _unsafe_globals(path)
        if not unsafe:
            raise _damaged(path, err) from err
    except Exception as err:  # torch/zipfile raise many types for a damaged file
        raise _damaged(path, err) from err
    refused = [name for name in unsafe if name not in LEGACY_GLOBALS]
    if refused:
        raise CheckpointError(
            f"{str(path)!r} names Python objects that a safe load refuses ({', '.join(refused)}); "
            "it was not loaded, and nothing in it ran; expected a checkpoint written by "
            "marl-manip train"
        )
    with torch.serialization.safe_globals(_legacy_globals()):
        state = torch.load(path, map_location="cpu", weights_only=True)
    warnings.warn(
        f"{str(path)!r} is a checkpoint of the earlier pickled format, converted on load; "
        f"`marl-manip convert-checkpoint {path}` rewrites it in the current one",
        LegacyCheckpointWarning,
        stacklevel=3,
    )
    return state


def _damaged(path: Path, err: Exception) -> CheckpointError:
    reason = str(err).splitlines()[0] if str(err) else type(err).__name__
    return CheckpointError(
        f"checkpoint {str(path)!r} is corrupt or truncated ({reason}); expected a complete "
        "file written by marl-manip train"
    )


def _unsafe_globals(path: Path) -> list[str]:
    """The globals a pickle in ``path`` names that torch's weights-only load does not allow
    (read from the pickle's opcodes; nothing is loaded)."""
    try:
        return list(torch.serialization.get_unsafe_globals_in_checkpoint(path))
    except Exception:  # not a readable torch file at all
        return []


def _legacy_globals() -> list[tuple[Any, str]]:
    """:data:`LEGACY_GLOBALS` as the objects this NumPy and tensordict provide."""
    from tensordict._reductions import _make_td

    reconstruct = np.ndarray.__reduce__(np.zeros(0))[0]  # numpy's own array constructor
    objects = {
        "numpy._core.multiarray._reconstruct": reconstruct,
        "numpy.core.multiarray._reconstruct": reconstruct,
        "numpy.ndarray": np.ndarray,
        "numpy.dtype": np.dtype,
        "numpy.dtypes.UInt32DType": type(np.dtype(np.uint32)),
        "tensordict._td.TensorDict": TensorDict,
        "tensordict._reductions._make_td": _make_td,
    }
    return [(objects[name], name) for name in LEGACY_GLOBALS]


def _from_format_1(state: dict[str, Any]) -> dict[str, Any]:
    """A format-1 state in the current format: NumPy's generator state and the collector's
    observations as plain data, the per-agent networks' parameters under their current names."""
    state = dict(state)
    if "rng" in state and isinstance(state["rng"].get("numpy"), tuple):
        state["rng"] = {**state["rng"], "numpy": _numpy_state(*state["rng"]["numpy"])}
    collection = state.get("collection")
    if collection is not None and isinstance(collection.get("carrier"), TensorDictBase):
        state["collection"] = {**collection, "carrier": _tensordict_to_plain(collection["carrier"])}
    state = _current_network_names(state)
    state["format"] = CHECKPOINT_FORMAT
    check_plain(state)
    return state


def convert_checkpoint(path: str | Path, out: str | Path | None = None) -> list[Path]:
    """Rewrite a checkpoint of the earlier format in the current one; returns the files written.

    ``path``: a checkpoint file, or a run directory (its ``checkpoint.pt`` and, if present,
    ``checkpoint.prev.pt``, each in place). ``out``: where a single file's conversion goes (default:
    over ``path``, atomically). Reading the old file is itself a safe load (module doc).
    """
    path = Path(path)
    if path.is_dir():
        if out is not None:
            raise ValueError(
                f"out={str(out)!r} is for a checkpoint file; {str(path)!r} is a folder"
            )
        sources = [p for p in (path / CHECKPOINT_NAME, path / PREVIOUS_CHECKPOINT_NAME)]
        sources = [p for p in sources if p.is_file()]
        if not sources:
            raise FileNotFoundError(f"no checkpoint at {str(path / CHECKPOINT_NAME)!r}")
        return [convert_checkpoint(p)[0] for p in sources]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", LegacyCheckpointWarning)
        state = load_checkpoint(path, parts=())
    return [save_checkpoint(state, path if out is None else out, keep_previous=False)]


def load_resume_checkpoint(path: str | Path) -> dict[str, Any] | None:
    """The checkpoint a resumed run continues from: ``path``, or if that is missing, corrupt or
    truncated, the previous one (with a one-line :class:`CheckpointFallbackWarning`); ``None`` when
    neither file exists. Both must hold :data:`RESUME_PARTS`.

    Raises:
        CheckpointError: a checkpoint exists but neither it nor the previous one can be read.
    """
    path = Path(path)
    prev = previous_path(path)
    if not path.is_file() and not prev.is_file():
        return None
    try:
        return load_checkpoint(path, RESUME_PARTS)
    except (FileNotFoundError, CheckpointError) as err:
        if not prev.is_file():
            if isinstance(err, FileNotFoundError):
                return None
            raise
        try:
            state = load_checkpoint(prev, RESUME_PARTS)
        except CheckpointError as prev_err:
            raise CheckpointError(f"{err}; the previous one as well: {prev_err}") from prev_err
        problem = "is missing" if isinstance(err, FileNotFoundError) else "is corrupt or truncated"
        warnings.warn(
            f"checkpoint {str(path)!r} {problem}; resuming from the previous one {str(prev)!r} "
            f"(episode {state['counters']['episodes']})",
            CheckpointFallbackWarning,
            stacklevel=2,
        )
        return state


def rng_state() -> dict[str, Any]:
    """The global RNG states of Python, NumPy and torch, as plain data."""
    return {
        "python": random.getstate(),
        "numpy": _numpy_state(*np.random.get_state()),
        "torch": torch.get_rng_state(),
    }


def _numpy_state(name: str, key: np.ndarray, pos: int, has_gauss: int, gauss: float) -> dict:
    """NumPy's legacy generator state (``np.random.get_state()``'s tuple) as plain data."""
    return {
        "bit_generator": name,
        "key": torch.from_numpy(np.asarray(key).astype(np.int64)),
        "pos": int(pos),
        "has_gauss": int(has_gauss),
        "gauss": float(gauss),
    }


def set_rng_state(state: dict[str, Any]) -> None:
    """Restore the states of :func:`rng_state`."""
    random.setstate(state["python"])
    numpy = state["numpy"]
    key = numpy["key"].numpy().astype(np.uint32)
    np.random.set_state(
        (numpy["bit_generator"], key, numpy["pos"], numpy["has_gauss"], numpy["gauss"])
    )
    torch.set_rng_state(state["torch"])


def _tensordict_to_plain(td: TensorDictBase) -> dict[str, Any]:
    """``td`` as ``{"batch_size": [...], "entries": {key: tensor or the same, nested}}``: every
    level keeps its own batch size (``("agents", ...)`` entries have one more dim)."""
    return {
        "batch_size": list(td.batch_size),
        "entries": {
            key: _tensordict_to_plain(value) if isinstance(value, TensorDictBase) else value
            for key, value in td.items()
        },
    }


def _tensordict_from_plain(state: dict[str, Any]) -> TensorDict:
    return TensorDict(
        {
            key: _tensordict_from_plain(value) if isinstance(value, dict) else value
            for key, value in state["entries"].items()
        },
        batch_size=state["batch_size"],
    )


def collection_state(collector, tracker) -> dict[str, Any]:
    """The sync collector's episodes in progress, as plain data: its own state (frames, trajectory
    ids), its env's episode state, the observations its next step acts on, and ``tracker``'s
    returns so far (an :class:`~marl_manip.trainers.train.EpisodeTracker`)."""
    return {
        "collector": collector.state_dict(),
        "env": collector.env.get_episode_state(),
        "carrier": _tensordict_to_plain(collector._carrier),
        "tracker": tracker.state_dict(),
    }


def restore_collection(collector, tracker, state: dict[str, Any]) -> None:
    """Put :func:`collection_state`'s episodes back into a collector built as the saved one was, so
    its next batch is the one the saved collector would have collected."""
    collector.load_state_dict(state["collector"])  # frames (random-frames phase), trajectory ids
    collector.env.set_episode_state(state["env"])
    # TorchRL's collector has no public way to set the observations its next step acts on (its
    # carrier) or its trajectory-id counter, which loading its state redraws for the carrier it
    # replaces here: these two lines are the one place that writes its private attributes.
    collector._carrier = _tensordict_from_plain(state["carrier"])
    collector._traj_pool.load_state_dict(state["collector"]["traj_pool"])
    tracker.load_state_dict(state["tracker"])


def save_run(job: TrainingJob, with_collection: bool = True) -> None:
    """Checkpoint a training job (a :class:`~marl_manip.trainers.train.TrainingJob`) at its
    ``checkpoint_path``, with the parts of the module doc: the episodes in progress when its
    collector is the sync one and ``with_collection`` (not after a collector failed mid-batch), the
    replay buffer when ``replay.in_checkpoint``, the updates since the last hard target copy, the
    best evaluation so far. Sets ``job.saved_at`` to the batch saved."""
    cfg, alg = job.cfg, job.alg
    state = {
        "config": dataclasses.asdict(cfg),
        "counters": dict(job.counters),
        "rng": rng_state(),
        "loss": alg.loss.state_dict(),
        "policy": alg.policy.state_dict(),
        "optimizer": job.optimizer.state_dict(),
        "eval_env": job.eval_env.get_episode_state(),
        "wall_clock_s": job.wall_clock(),
        "wandb_run_id": job.logger.wandb_run_id,
    }
    if job.best is not None:
        state["best_eval"] = dict(job.best)
    if isinstance(alg.target_updater, HardUpdate):  # updates since the last hard copy
        state["target_updater"] = {"counter": alg.target_updater.counter}
    if job.exact_resume and with_collection:
        state["collection"] = collection_state(job.collector, job.tracker)
    if cfg.replay.in_checkpoint:
        state["replay"] = replay_state(job.buffer)
    save_checkpoint(state, job.checkpoint_path)
    job.saved_at = job.counters["batches"]


def restore_learner(state: dict[str, Any], alg, optimizer, buffer, eval_env) -> None:
    """Load a :func:`save_run` checkpoint's learner into objects built from its config: the loss's
    networks, the policy (and its exploration state), the optimiser, the updates since the last
    hard target copy, the replay buffer (when saved) and the evaluation env's episodes."""
    alg.loss.load_state_dict(state["loss"])
    alg.policy.load_state_dict(state["policy"])
    optimizer.load_state_dict(state["optimizer"])
    if "replay" in state:
        load_replay_state(buffer, state["replay"])
    if "target_updater" in state:
        alg.target_updater.counter = state["target_updater"]["counter"]
    if "eval_env" in state:
        eval_env.set_episode_state(state["eval_env"])
    alg.sync_acting_network()

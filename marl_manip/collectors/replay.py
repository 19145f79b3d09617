"""``make_replay_buffer``: TorchRL's ``TensorDictReplayBuffer`` on a lazy storage, seeded.

Storages: ``"lazy_tensor"`` (:class:`~torchrl.data.LazyTensorStorage`, RAM) or ``"lazy_memmap"``
(:class:`~torchrl.data.LazyMemmapStorage`, memory-mapped files under ``scratch_dir``, for buffers
larger than RAM). Both allocate on the first ``extend``, from its TensorDict layout.

Samplers: ``"uniform"`` (:class:`~torchrl.data.RandomSampler`, with replacement) draws from the
buffer's own ``torch.Generator``, seeded with ``seed``: the same seed and the same writes give the
same sampled indices, independent of the global torch RNG. ``"prioritized"``
(:class:`~torchrl.data.PrioritizedSampler`) needs TorchRL's C++ extension ``torchrl._torchrl``;
where it does not load (a torchrl wheel built for another torch), :func:`make_replay_buffer`
raises a ``RuntimeError`` that says so; :func:`prioritized_replay_available` tells in advance.

Sampling: a uniform buffer without prefetch is a :class:`UniformReplayBuffer`, whose ``sample()``
draws the indices from its sampler and gathers them from its storage directly (the RAM storage's
entries by ``torch.index_select``): the batch, its ``"index"`` and the generator's draws of
TorchRL's ``sample()``, without the machinery around them (locks, the info dict, collation,
transforms) that costs as much as the gather.

Checkpoints: ``buffer.state_dict()`` holds the contents (plain tensors, also for the memmap
storage), the write cursor, the sampler's state and the generator's state;
``load_state_dict`` into a buffer built with the same arguments restores all four, so sampling
continues exactly where it stopped. :func:`replay_state` is the same with only the written rows (a
checkpoint grows with the data, not with the capacity); :func:`load_replay_state` loads it.
``buffer.dumps(dir)`` / ``buffer.loads(dir)`` do the same
through files (cheaper for large memmap buffers). Both are tested for both storages. With
``prefetch > 1`` batches are drawn by concurrent threads, so the seeded order is not guaranteed.
"""

from __future__ import annotations

import functools
import tempfile
from collections import OrderedDict

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import (
    LazyMemmapStorage,
    LazyTensorStorage,
    PrioritizedSampler,
    RandomSampler,
    TensorDictReplayBuffer,
)

from marl_manip.checks import check_int, is_real

__all__ = [
    "UniformReplayBuffer",
    "REPLAY_SAMPLERS",
    "REPLAY_STORAGES",
    "make_replay_buffer",
    "prioritized_replay_available",
    "prioritized_replay_unavailable_reason",
    "load_replay_state",
    "replay_state",
]

REPLAY_STORAGES = ("lazy_tensor", "lazy_memmap")
REPLAY_SAMPLERS = ("uniform", "prioritized")

_NO_EXTENSION = (
    "sampler='prioritized' needs TorchRL's C++ extension torchrl._torchrl (its segment trees), "
    "which is unavailable for this torch build (torch {torch}; {reason}). Use sampler='uniform', "
    "or install a torchrl wheel built against this torch version."
)


@functools.cache
def prioritized_replay_unavailable_reason() -> str | None:
    """Why TorchRL's prioritized sampler cannot be built here, or ``None`` if it can.

    Imports ``torchrl._torchrl`` and builds one tiny segment tree of each kind the sampler uses.

    Example:
        >>> reason = prioritized_replay_unavailable_reason()
        >>> reason is None or isinstance(reason, str)
        True
    """
    try:
        from torchrl._torchrl import (
            MinSegmentTreeFp32,
            MinSegmentTreeFp64,
            SumSegmentTreeFp32,
            SumSegmentTreeFp64,
        )

        for tree in (
            SumSegmentTreeFp32,
            MinSegmentTreeFp32,
            SumSegmentTreeFp64,
            MinSegmentTreeFp64,
        ):
            tree(2)
    except (ImportError, OSError, RuntimeError) as err:  # missing .so, or undefined symbols
        first_line = str(err).splitlines()[0] if str(err) else ""
        return f"{type(err).__name__}: {first_line[:200]}"
    return None


def prioritized_replay_available() -> bool:
    """Whether ``make_replay_buffer(..., sampler="prioritized")`` can work here.

    Example:
        >>> isinstance(prioritized_replay_available(), bool)
        True
    """
    return prioritized_replay_unavailable_reason() is None


def make_replay_buffer(
    capacity: int,
    batch_size: int,
    *,
    storage: str = "lazy_tensor",
    sampler: str = "uniform",
    scratch_dir: str | None = None,
    prefetch: int | None = None,
    seed: int | None = None,
    alpha: float = 0.6,
    beta: float = 0.4,
    priority_key: str = "td_error",
    device: str | torch.device = "cpu",
) -> TensorDictReplayBuffer:
    """Build a ``TensorDictReplayBuffer`` of ``capacity`` transitions that samples ``batch_size``.

    ``extend`` it with flat batches ``[N]`` (a collector's ``[..., T]`` batch ``.reshape(-1)``);
    ``sample()`` returns ``[batch_size]`` with the stored keys plus ``"index"`` (and, prioritized,
    ``priority_weight``).

    Args:
        capacity: transitions kept (first in, first out once full).
        batch_size: transitions per ``sample()``.

    Keyword Args:
        storage: ``"lazy_tensor"`` (default) or ``"lazy_memmap"``.
        sampler: ``"uniform"`` (default) or ``"prioritized"``.
        scratch_dir: directory of the memmap files (``"lazy_memmap"``; a fresh temporary directory
            if ``None``). Its previous files are overwritten: restore contents through
            ``load_state_dict``/``loads``. Ignored by ``"lazy_tensor"``.
        prefetch: batches sampled ahead in a background thread (``None``: none).
        seed: seeds the buffer's sampling generator (``None``: a nondeterministic generator).
        alpha, beta: prioritization exponent and importance-sampling exponent (``"prioritized"``).
        priority_key: key read by ``update_tensordict_priority`` (``"prioritized"``).
        device: where sampled batches are put.

    Raises:
        ValueError: ``capacity < 1``, ``batch_size < 1`` or above ``capacity``, ``prefetch < 1``,
            an unknown ``storage``/``sampler``, ``alpha``/``beta`` negative.
        TypeError: a non-integer count or seed.
        RuntimeError: ``sampler="prioritized"`` without TorchRL's C++ extension (see module doc).

    Example:
        >>> from tensordict import TensorDict
        >>> rb = make_replay_buffer(100, 4, seed=0)
        >>> _ = rb.extend(TensorDict({"obs": torch.arange(10.0).unsqueeze(-1)}, batch_size=[10]))
        >>> sample = rb.sample()
        >>> sample.batch_size, sample["obs"].shape, len(rb)
        (torch.Size([4]), torch.Size([4, 1]), 10)
        >>> rb2 = make_replay_buffer(100, 4, seed=0)
        >>> rb2.load_state_dict(rb.state_dict())
        >>> bool((rb2.sample()["index"] == rb.sample()["index"]).all())
        True
    """
    check_int("capacity", capacity, minimum=1)
    check_int("batch_size", batch_size, minimum=1)
    if batch_size > capacity:
        raise ValueError(f"batch_size={batch_size} must be <= capacity={capacity}")
    if prefetch is not None:
        check_int("prefetch", prefetch, minimum=1)
    if seed is not None:
        check_int("seed", seed, minimum=0)
    if storage not in REPLAY_STORAGES:
        raise ValueError(f"storage must be one of {REPLAY_STORAGES}, got {storage!r}")
    if sampler not in REPLAY_SAMPLERS:
        raise ValueError(f"sampler must be one of {REPLAY_SAMPLERS}, got {sampler!r}")

    if storage == "lazy_tensor":
        store = LazyTensorStorage(capacity, device=device)
    else:
        if scratch_dir is None:
            scratch_dir = tempfile.mkdtemp(prefix="marl_manip_replay_")
        # existsok: a resumed run reuses its scratch_dir; the contents come from the checkpoint.
        store = LazyMemmapStorage(capacity, scratch_dir=scratch_dir, device=device, existsok=True)

    if sampler == "uniform":
        sample_from = RandomSampler()
    else:
        for name, value in (("alpha", alpha), ("beta", beta)):
            if not is_real(value) or value < 0:
                raise ValueError(f"{name} must be a float >= 0, got {value!r}")
        sample_from = _prioritized_sampler(capacity, float(alpha), float(beta))

    generator = None
    if seed is not None:
        generator = torch.Generator()
        generator.manual_seed(seed)
    plain = sampler == "uniform" and prefetch is None
    return (UniformReplayBuffer if plain else TensorDictReplayBuffer)(
        storage=store,
        sampler=sample_from,
        batch_size=batch_size,
        prefetch=prefetch,
        generator=generator,
        priority_key=priority_key,
    )


class UniformReplayBuffer(TensorDictReplayBuffer):
    """A ``TensorDictReplayBuffer`` on a ``RandomSampler``, without prefetch or transforms, that
    samples and is written from one thread (as the trainer's loop does).

    ``sample()`` with no arguments returns what TorchRL's ``sample()`` returns, the same rows and
    ``"index"`` from the same generator draws, by the sampler's ``sample(storage, batch_size)``
    and the storage's ``get``; a call with arguments goes TorchRL's way.

    Example:
        >>> from tensordict import TensorDict
        >>> rb = make_replay_buffer(100, 4, seed=0)
        >>> _ = rb.extend(TensorDict({"obs": torch.arange(10.0)}, batch_size=[10]))
        >>> batch = rb.sample()
        >>> bool((batch["obs"] == batch["index"]).all()), batch.batch_size
        (True, torch.Size([4]))
    """

    def sample(self, *args, **kwargs):
        if args or kwargs or len(self.transform) or self.batch_size is None:
            return super().sample(*args, **kwargs)
        index, _ = self.sampler.sample(self.storage, self.batch_size)
        storage, data = self.storage, None
        if (
            type(storage) is LazyTensorStorage
            and storage.initialized
            and storage.ndim == 1
            and type(index) is torch.Tensor
        ):
            data = _index_select(storage._storage, index)
        if data is None:  # a memmap storage, or leaves other than tensors: the storage's get
            data = storage.get(index)
        data.set("index", index)
        return data


def _index_select(rows: TensorDictBase, index: torch.Tensor) -> TensorDict | None:
    """``rows[index]`` for a tensordict of plain tensors and tensordicts (a
    :class:`~torchrl.data.LazyTensorStorage`'s) and an int64 ``index [B]`` of valid rows: the same
    entries, batch sizes and device, gathered by ``torch.index_select`` (a few microseconds less
    per entry than indexing) without the storage's slice to its written rows; ``None`` when an
    entry is something else."""
    batch = torch.Size([index.shape[0]])

    def select(node: TensorDictBase, batch_size: torch.Size) -> TensorDict | None:
        source = {}
        for key, value in node.items():
            if type(value) is torch.Tensor:
                source[key] = torch.index_select(value, 0, index)
            elif type(value) is TensorDict:
                source[key] = select(value, batch_size + value.batch_size[1:])
                if source[key] is None:
                    return None
            else:
                return None
        return TensorDict._new_unsafe(source=source, batch_size=batch_size, device=node.device)

    return select(rows, batch)


def _prioritized_sampler(capacity: int, alpha: float, beta: float) -> PrioritizedSampler:
    reason = prioritized_replay_unavailable_reason()
    if reason is not None:
        raise RuntimeError(_NO_EXTENSION.format(torch=torch.__version__, reason=reason))
    try:
        return PrioritizedSampler(capacity, alpha=alpha, beta=beta)
    except RuntimeError as err:  # TorchRL's bare "SumSegmentTreeFp32 is not available"
        if "is not available" not in str(err):
            raise
        raise RuntimeError(_NO_EXTENSION.format(torch=torch.__version__, reason=str(err))) from err


def replay_state(buffer: TensorDictReplayBuffer) -> dict:
    """``buffer.state_dict()`` with only its written rows: a buffer filled to ``n`` of its
    ``capacity`` rows stores ``n`` (the rest were never written, and sampling never reads them).
    :func:`load_replay_state` restores it."""
    state = buffer.state_dict()
    storage = state["_storage"]
    rows = storage["_len"]
    entries = {
        k: v[:rows].as_subclass(torch.Tensor).clone() for k, v in storage["_storage"].items()
    }
    storage["_storage"] = _with_rows(storage["_storage"], entries, rows)
    return state


def load_replay_state(buffer: TensorDictReplayBuffer, state: dict) -> None:
    """Load a :func:`replay_state` (or a full ``state_dict``) into a buffer built with the same
    arguments: the rows are put back into storage of the buffer's whole capacity.

    Raises:
        ValueError: the state holds more rows than the buffer's capacity.
    """
    storage = state["_storage"]
    capacity = buffer.storage.max_size
    entries = {}
    for key, value in storage["_storage"].items():
        if value.shape[0] > capacity:
            raise ValueError(
                f"replay state has {value.shape[0]} rows of {key!r}; this buffer holds {capacity}"
            )
        pad = value.new_zeros((capacity - value.shape[0], *value.shape[1:]))
        entries[key] = torch.cat([value, pad]) if len(pad) else value
    storage = {**storage, "_storage": _with_rows(storage["_storage"], entries, capacity)}
    buffer.load_state_dict({**state, "_storage": storage})


def _with_rows(saved: OrderedDict, entries: dict, rows: int) -> OrderedDict:
    """A storage's TensorDict ``state_dict`` holding ``entries`` instead, its batch sizes (kept in
    the dict's ``_metadata``, one per nested TensorDict) starting with ``rows``."""
    out = OrderedDict(entries)
    out._metadata = {
        key: {**meta, "batch_size": torch.Size([rows, *meta["batch_size"][1:]])}
        for key, meta in saved._metadata.items()
    }
    return out

"""make_replay_buffer: seeded uniform sampling, both storages, checkpoints, prioritized branch."""

from __future__ import annotations

import io
import shutil

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import TensorDictReplayBuffer

from marl_manip.collectors import (
    REPLAY_SAMPLERS,
    REPLAY_STORAGES,
    UniformReplayBuffer,
    load_replay_state,
    make_replay_buffer,
    prioritized_replay_available,
    prioritized_replay_unavailable_reason,
    replay_state,
)

from .collector_helpers import KEYS, make_env


def _data(n: int, start: int = 0) -> TensorDict:
    """``n`` transitions whose every entry encodes its row number."""
    rows = torch.arange(start, start + n, dtype=torch.float32)
    return TensorDict(
        {"obs": rows.unsqueeze(-1).expand(n, 3).clone(), "next": {"reward": rows.unsqueeze(-1)}},
        batch_size=[n],
    )


def _indices(rb, k: int = 5) -> list[list[int]]:
    return [rb.sample()["index"].tolist() for _ in range(k)]


@pytest.mark.parametrize("storage", REPLAY_STORAGES)
def test_uniform_sampling_is_seeded(storage, tmp_path):
    def draws(seed, sub):
        rb = make_replay_buffer(64, 8, storage=storage, seed=seed, scratch_dir=str(tmp_path / sub))
        rb.extend(_data(40))
        torch.manual_seed(seed + 1000)  # the global RNG must not matter
        return _indices(rb)

    assert draws(0, "a") == draws(0, "b"), "same seed gave different sampled indices"
    assert draws(0, "c") != draws(1, "d"), "seeds 0 and 1 gave the same sampled indices"


@pytest.mark.parametrize("storage", REPLAY_STORAGES)
def test_uniform_sample_is_torchrls_sample_bit_for_bit(storage, tmp_path):
    """The uniform buffer's own ``sample()`` gives TorchRL's batch: same rows, keys, index."""
    buffers = []
    for sub in ("ours", "torchrl"):
        rb = make_replay_buffer(64, 8, storage=storage, seed=0, scratch_dir=str(tmp_path / sub))
        rb.extend(_data(40))
        buffers.append(rb)
    ours, torchrl = buffers
    assert isinstance(ours, UniformReplayBuffer), "a uniform buffer is not the UniformReplayBuffer"
    for draw in range(5):
        a, b = ours.sample(), TensorDictReplayBuffer.sample(torchrl)
        assert set(a.keys(True, True)) == set(b.keys(True, True)), f"draw {draw}: other keys"
        assert a.batch_size == b.batch_size and (a == b).all(), f"draw {draw}: other rows"
        assert (a["obs"][:, 0] == a["index"]).all(), f"draw {draw}: rows not at their index"


@pytest.mark.parametrize("rows", [40, 64], ids=["partly_written", "full"])
def test_uniform_sample_keeps_group_batch_dims_and_dtypes(rows):
    """Entries in an agent group ``[B, n_agents]`` come back with their batch dims and dtypes, in
    a partly written and in a full buffer, as TorchRL's ``sample()`` gives them."""

    def data() -> TensorDict:
        n = torch.arange(rows)
        group = {
            "action": n.unsqueeze(-1).expand(rows, 2).clone(),
            "observation": n.float().reshape(rows, 1, 1).expand(rows, 2, 3).clone(),
            "done": (n % 2 == 0).reshape(rows, 1, 1).expand(rows, 2, 1).clone(),
        }
        after = TensorDict({"agents": TensorDict(group, [rows, 2]), "done": n.unsqueeze(-1) > 5})
        return TensorDict({"agents": TensorDict(group, [rows, 2]), "next": after}, [rows])

    ours, torchrl = (make_replay_buffer(64, 16, seed=0) for _ in range(2))
    for rb in (ours, torchrl):
        rb.extend(data())
    for draw in range(3):
        a, b = ours.sample(), TensorDictReplayBuffer.sample(torchrl)
        assert set(a.keys(True, True)) == set(b.keys(True, True)), f"draw {draw}: other keys"
        for key in b.keys(True):
            assert a[key].shape == b[key].shape, f"draw {draw}: {key} has another shape"
            if not isinstance(b[key], TensorDict):
                assert a[key].dtype == b[key].dtype and torch.equal(a[key], b[key]), key
        assert a["agents"].batch_size == (16, 2) and a["next", "agents"].batch_size == (16, 2)
        assert (a["agents", "action"][:, 0] == a["index"]).all(), f"draw {draw}: other rows"


@pytest.mark.parametrize("storage", REPLAY_STORAGES)
def test_stores_flattened_collector_batches(storage, tmp_path):
    env = make_env()
    rollout = env.rollout(5, break_when_any_done=False)  # [B=4, T=5]
    env.close()
    rb = make_replay_buffer(100, 6, storage=storage, seed=0, scratch_dir=str(tmp_path))
    rb.extend(rollout.reshape(-1))
    sample = rb.sample()
    assert len(rb) == 20, f"buffer holds {len(rb)} transitions, expected 4 * 5"
    assert sample.batch_size == torch.Size([6]), f"sample batch size {sample.batch_size}"
    n, obs_dim = env.n_agents, rollout[KEYS.observation].shape[-1]
    assert sample[KEYS.observation].shape == (6, n, obs_dim), "observation shape lost in storage"
    assert sample[("next", *KEYS.reward)].shape == (6, n, 1), (
        "per-agent reward shape lost in storage"
    )
    flat = rollout.reshape(-1)
    assert torch.equal(sample[KEYS.observation], flat[sample["index"]][KEYS.observation]), (
        "the sampled rows are not the stored rows at the returned indices"
    )


def test_full_buffer_keeps_the_latest_transitions():
    rb = make_replay_buffer(8, 4, seed=0)
    rb.extend(_data(12))
    kept = sorted(rb[:]["next", "reward"].squeeze(-1).tolist())
    assert len(rb) == 8 and kept == [float(i) for i in range(4, 12)], f"kept rows {kept}"


@pytest.mark.parametrize("storage", REPLAY_STORAGES)
def test_state_dict_round_trip_through_torch_save(storage, tmp_path):
    rb = make_replay_buffer(32, 4, storage=storage, seed=0, scratch_dir=str(tmp_path / "a"))
    rb.extend(_data(20))
    _indices(rb, 3)  # advance the generator: the restored buffer must continue from here
    file = io.BytesIO()
    torch.save(rb.state_dict(), file)
    file.seek(0)
    state = torch.load(file, weights_only=True)  # a safe load is enough: plain tensors and ints
    shutil.rmtree(tmp_path / "a", ignore_errors=True)  # the checkpoint must not need the files
    restored = make_replay_buffer(32, 4, storage=storage, seed=99, scratch_dir=str(tmp_path / "b"))
    restored.load_state_dict(state)
    assert len(restored) == 20, f"restored buffer holds {len(restored)} transitions"
    assert torch.equal(restored[:20]["obs"], _data(20)["obs"]), "restored contents differ"
    want = _indices(rb)
    assert _indices(restored) == want, "restored buffer does not continue the sampled sequence"
    restored.extend(_data(4, start=100))  # the write cursor was restored too
    rb.extend(_data(4, start=100))
    assert torch.equal(restored[:]["obs"], rb[:]["obs"]), "restored buffer writes elsewhere"


@pytest.mark.parametrize("storage", REPLAY_STORAGES)
def test_replay_state_stores_the_written_rows_and_restores_the_buffer(storage, tmp_path):
    rb = make_replay_buffer(1000, 4, storage=storage, seed=0, scratch_dir=str(tmp_path / "a"))
    rb.extend(_data(20))
    _indices(rb, 3)
    file = io.BytesIO()
    torch.save(replay_state(rb), file)
    assert file.tell() < 20_000, f"{file.tell()} bytes for 20 rows: the capacity was stored"
    file.seek(0)
    state = torch.load(file, weights_only=True)
    assert {len(v) for v in state["_storage"]["_storage"].values()} == {20}
    restored = make_replay_buffer(1000, 4, storage=storage, seed=9, scratch_dir=str(tmp_path / "b"))
    load_replay_state(restored, state)
    assert len(restored) == 20 and torch.equal(restored[:20]["obs"], _data(20)["obs"])
    assert _indices(restored) == _indices(rb), "restored buffer does not continue the sequence"
    restored.extend(_data(4, start=100))  # the storage has its whole capacity again
    rb.extend(_data(4, start=100))
    assert torch.equal(restored[:]["obs"], rb[:]["obs"]), "restored buffer writes elsewhere"
    small = make_replay_buffer(10, 4, storage=storage, scratch_dir=str(tmp_path / "c"))
    with pytest.raises(ValueError, match="20 rows of .*this buffer holds 10"):
        load_replay_state(small, state)


@pytest.mark.parametrize("storage", REPLAY_STORAGES)
def test_dumps_loads_round_trip(storage, tmp_path):
    rb = make_replay_buffer(32, 4, storage=storage, seed=0, scratch_dir=str(tmp_path / "a"))
    rb.extend(_data(20))
    _indices(rb, 2)
    rb.dumps(tmp_path / "ckpt")
    restored = make_replay_buffer(32, 4, storage=storage, seed=7, scratch_dir=str(tmp_path / "b"))
    restored.loads(tmp_path / "ckpt")
    assert len(restored) == 20 and torch.equal(restored[:20]["obs"], _data(20)["obs"]), (
        "loads did not restore the contents"
    )
    assert _indices(restored) == _indices(rb), "loads did not restore the sampler generator"


def test_memmap_writes_under_scratch_dir_and_reuses_it(tmp_path):
    scratch = tmp_path / "replay"
    rb = make_replay_buffer(16, 2, storage="lazy_memmap", scratch_dir=str(scratch), seed=0)
    rb.extend(_data(5))
    assert any(p.suffix == ".memmap" for p in scratch.rglob("*")), "no memmap file in scratch_dir"
    again = make_replay_buffer(16, 2, storage="lazy_memmap", scratch_dir=str(scratch), seed=0)
    again.extend(_data(3, start=50))  # a resumed run reuses its scratch_dir
    assert again[:3]["next", "reward"].squeeze(-1).tolist() == [50.0, 51.0, 52.0]


def test_prefetch_returns_full_batches():
    rb = make_replay_buffer(32, 4, seed=0, prefetch=2)
    rb.extend(_data(10))
    sizes = [rb.sample().batch_size for _ in range(4)]
    assert sizes == [torch.Size([4])] * 4, f"prefetched sample sizes {sizes}"


def test_prioritized_sampler_works_or_says_why():
    if prioritized_replay_available():
        rb = make_replay_buffer(16, 64, sampler="prioritized", alpha=1.0, beta=1.0, seed=0)
        rb.extend(_data(16))
        sample = rb.sample()
        td_error = (sample["index"] == 3).float() * 100.0 + 1e-3  # row 3 gets nearly all mass
        sample.set("td_error", td_error)
        rb.update_tensordict_priority(sample)
        share = (rb.sample()["index"] == 3).float().mean()
        assert share > 0.5, f"a dominant priority should dominate sampling, got share {share}"
        assert "priority_weight" in rb.sample().keys(), "prioritized samples lack IS weights"
    else:
        reason = prioritized_replay_unavailable_reason()
        assert reason, "unavailable without a reason"
        with pytest.raises(RuntimeError) as info:
            make_replay_buffer(16, 4, sampler="prioritized")
        message = str(info.value)
        for part in (
            "torchrl._torchrl",
            "unavailable for this torch build",
            "sampler='uniform'",
            torch.__version__,
        ):
            assert part in message, f"{part!r} missing from the error: {message}"
        assert not message.startswith("SumSegmentTreeFp32"), "TorchRL's bare error leaked out"


@pytest.mark.parametrize(
    ("kwargs", "error", "match"),
    [
        ({"capacity": 0}, ValueError, "capacity must be >= 1"),
        ({"batch_size": 0}, ValueError, "batch_size must be >= 1"),
        ({"batch_size": 200}, ValueError, "must be <= capacity"),
        ({"capacity": 10.5}, TypeError, "capacity must be an int"),
        ({"storage": "list"}, ValueError, "storage must be one of"),
        ({"sampler": "slice"}, ValueError, "sampler must be one of"),
        ({"prefetch": 0}, ValueError, "prefetch must be >= 1"),
        ({"seed": -1}, ValueError, "seed must be >= 0"),
        ({"sampler": "prioritized", "alpha": -0.5}, ValueError, "alpha must be a float >= 0"),
        ({"sampler": "prioritized", "beta": True}, ValueError, "beta must be a float >= 0"),
    ],
)
def test_bad_arguments_raise_clear_errors(kwargs, error, match):
    args = {"capacity": 100, "batch_size": 8}
    args.update(kwargs)
    capacity, batch_size = args.pop("capacity"), args.pop("batch_size")
    with pytest.raises(error, match=match):
        make_replay_buffer(capacity, batch_size, **args)


def test_replay_choices_are_the_documented_ones():
    assert REPLAY_STORAGES == ("lazy_tensor", "lazy_memmap")
    assert REPLAY_SAMPLERS == ("uniform", "prioritized")

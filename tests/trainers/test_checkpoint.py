"""Checkpoints are atomic: an interrupted write leaves the previous checkpoint intact, no debris."""

from __future__ import annotations

import pytest
import torch

from marl_manip.trainers import checkpoint as ckpt_lib


def test_round_trip(tmp_path):
    path = tmp_path / "run" / "checkpoint.pt"
    state = {"counters": {"episodes": 7}, "weights": torch.arange(5.0)}
    ckpt_lib.save_checkpoint(state, path)
    loaded = ckpt_lib.load_checkpoint(path)
    assert loaded["counters"] == {"episodes": 7}
    assert torch.equal(loaded["weights"], torch.arange(5.0))


def test_interrupted_write_keeps_previous_checkpoint(tmp_path, monkeypatch):
    path = tmp_path / "checkpoint.pt"
    ckpt_lib.save_checkpoint({"counters": {"episodes": 1}}, path)
    real_save = torch.save

    def torn_save(obj, f, *args, **kwargs):
        f.write(b"\x80\x02partial")  # some bytes reach the temp file, then the writer dies
        raise KeyboardInterrupt

    monkeypatch.setattr(ckpt_lib.torch, "save", torn_save)
    with pytest.raises(KeyboardInterrupt):
        ckpt_lib.save_checkpoint({"counters": {"episodes": 2}}, path)
    monkeypatch.setattr(ckpt_lib.torch, "save", real_save)
    assert ckpt_lib.load_checkpoint(path)["counters"] == {"episodes": 1}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["checkpoint.pt"], "temp file left behind"


def test_missing_checkpoint_names_the_path(tmp_path):
    with pytest.raises(FileNotFoundError, match="nope.pt"):
        ckpt_lib.load_checkpoint(tmp_path / "nope.pt")


def test_rng_state_round_trip():
    state = ckpt_lib.rng_state()
    a = torch.rand(3)
    ckpt_lib.set_rng_state(state)
    assert torch.equal(torch.rand(3), a)


def test_previous_checkpoint_is_kept_beside_the_latest(tmp_path):
    path = tmp_path / "checkpoint.pt"
    for episodes in (1, 2, 3):
        ckpt_lib.save_checkpoint({"counters": {"episodes": episodes}}, path)
    assert ckpt_lib.load_checkpoint(path)["counters"] == {"episodes": 3}
    previous = ckpt_lib.load_checkpoint(tmp_path / "checkpoint.prev.pt")
    assert previous["counters"] == {"episodes": 2}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["checkpoint.prev.pt", "checkpoint.pt"]


@pytest.mark.parametrize("damage", ["truncated", "garbage", "empty"])
def test_damaged_latest_falls_back_to_the_previous_one(tmp_path, damage):
    path = tmp_path / "checkpoint.pt"
    ckpt_lib.save_checkpoint({"counters": {"episodes": 6}, "w": torch.zeros(1000)}, path)
    ckpt_lib.save_checkpoint({"counters": {"episodes": 12}, "w": torch.ones(1000)}, path)
    data = path.read_bytes()
    path.write_bytes(
        {"truncated": data[: len(data) // 2], "garbage": b"not a zip", "empty": b""}[damage]
    )
    with pytest.raises(ckpt_lib.CheckpointError, match="checkpoint.pt' is corrupt or truncated"):
        ckpt_lib.load_checkpoint(path)
    with pytest.warns(ckpt_lib.CheckpointFallbackWarning) as caught:
        state = ckpt_lib.load_resume_checkpoint(path)
    assert state["counters"] == {"episodes": 6} and torch.equal(state["w"], torch.zeros(1000))
    (message,) = [str(w.message) for w in caught]
    assert "\n" not in message and "checkpoint.prev.pt" in message and "(episode 6)" in message


def test_both_checkpoints_damaged_is_an_error_naming_both(tmp_path):
    path = tmp_path / "checkpoint.pt"
    ckpt_lib.save_checkpoint({"counters": {"episodes": 6}}, path)
    ckpt_lib.save_checkpoint({"counters": {"episodes": 12}}, path)
    for p in (path, tmp_path / "checkpoint.prev.pt"):
        p.write_bytes(p.read_bytes()[:20])
    with pytest.raises(ckpt_lib.CheckpointError, match="checkpoint.pt.*checkpoint.prev.pt"):
        ckpt_lib.load_resume_checkpoint(path)


def test_resume_without_any_checkpoint_starts_fresh(tmp_path):
    assert ckpt_lib.load_resume_checkpoint(tmp_path / "checkpoint.pt") is None


def test_not_a_checkpoint_is_named(tmp_path):
    torch.save([1, 2, 3], tmp_path / "checkpoint.pt")
    with pytest.raises(ckpt_lib.CheckpointError, match="not a marl-manip checkpoint.*list"):
        ckpt_lib.load_checkpoint(tmp_path / "checkpoint.pt")

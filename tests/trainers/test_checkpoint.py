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

"""Checkpoints are atomic (an interrupted write leaves the previous checkpoint intact, no debris),
plain data (a weights-only load reads them; a file that would run code is refused before it runs),
and complete (a file without a part the caller needs gets one line naming it)."""

from __future__ import annotations

import json
import os
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from marl_manip.cli import main
from marl_manip.trainers import checkpoint as ckpt_lib
from marl_manip.trainers.config import merge_config
from marl_manip.trainers.train import train

# A checkpoint written by marl-manip train before checkpoints were plain data (format 1: NumPy's
# generator state pickled as an array, the collector's observations as a TensorDict): two planar
# arms, hidden [16, 16], replay capacity 256, 13 episodes.
LEGACY = Path(__file__).parent / "data" / "legacy_checkpoint.pt"


def _state(episodes: int, **extra) -> dict:
    """A small state with every part a resumed run needs."""
    return {
        "config": {"seed": 0},
        "counters": {"episodes": episodes},
        "loss": {"w": torch.zeros(2)},
        "policy": {},
        "optimizer": {},
        "rng": ckpt_lib.rng_state(),
        **extra,
    }


def test_round_trip(tmp_path):
    path = tmp_path / "run" / "checkpoint.pt"
    ckpt_lib.save_checkpoint(_state(7, weights=torch.arange(5.0)), path)
    loaded = ckpt_lib.load_checkpoint(path)
    assert loaded["counters"] == {"episodes": 7} and loaded["format"] == ckpt_lib.CHECKPOINT_FORMAT
    assert torch.equal(loaded["weights"], torch.arange(5.0))


def test_interrupted_write_keeps_previous_checkpoint(tmp_path, monkeypatch):
    path = tmp_path / "checkpoint.pt"
    ckpt_lib.save_checkpoint(_state(1), path)
    real_save = torch.save

    def torn_save(obj, f, *args, **kwargs):
        f.write(b"\x80\x02partial")  # some bytes reach the temp file, then the writer dies
        raise KeyboardInterrupt

    monkeypatch.setattr(ckpt_lib.torch, "save", torn_save)
    with pytest.raises(KeyboardInterrupt):
        ckpt_lib.save_checkpoint(_state(2), path)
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
        ckpt_lib.save_checkpoint(_state(episodes), path)
    assert ckpt_lib.load_checkpoint(path)["counters"] == {"episodes": 3}
    previous = ckpt_lib.load_checkpoint(tmp_path / "checkpoint.prev.pt")
    assert previous["counters"] == {"episodes": 2}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["checkpoint.prev.pt", "checkpoint.pt"]


@pytest.mark.parametrize("damage", ["truncated", "garbage", "empty"])
def test_damaged_latest_falls_back_to_the_previous_one(tmp_path, damage):
    path = tmp_path / "checkpoint.pt"
    ckpt_lib.save_checkpoint(_state(6, w=torch.zeros(1000)), path)
    ckpt_lib.save_checkpoint(_state(12, w=torch.ones(1000)), path)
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
    ckpt_lib.save_checkpoint(_state(6), path)
    ckpt_lib.save_checkpoint(_state(12), path)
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


class _Boom:
    """Unpickling this runs a shell command: the kind of file a safe load must refuse."""

    def __reduce__(self):
        return (os.system, ("touch PWNED",))


def _malicious(path: Path) -> Path:
    torch.save({"counters": {"episodes": 1}, "config": {}, "loss": {}, "x": _Boom()}, path)
    return path


def test_a_file_that_would_run_code_is_refused_before_it_runs(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    path = _malicious(tmp_path / "checkpoint.pt")
    with pytest.raises(ckpt_lib.CheckpointError, match="safe load refuses.*system") as err:
        ckpt_lib.load_checkpoint(path)
    assert "\n" not in str(err.value)
    with pytest.raises(ckpt_lib.CheckpointError, match="safe load refuses"):
        ckpt_lib.load_resume_checkpoint(path)
    assert not (tmp_path / "PWNED").exists(), "loading the checkpoint ran its command"


@pytest.mark.parametrize("verb", ["eval", "render", "export"])
def test_cli_refuses_a_file_that_would_run_code(tmp_path, monkeypatch, capsys, verb):
    monkeypatch.chdir(tmp_path)
    path = _malicious(tmp_path / "shared.pt")
    extra = [f"out={tmp_path / 'v.gif'}"] if verb == "render" else []
    assert main([verb, f"checkpoint={path}", *extra]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"marl-manip {verb}: error: ") and "safe load refuses" in err, err
    assert "\n" not in err and not (tmp_path / "PWNED").exists()


def test_init_from_refuses_a_file_that_would_run_code(tmp_path, monkeypatch, tiny_overrides):
    from marl_manip.trainers.config import load_config

    monkeypatch.chdir(tmp_path)
    path = _malicious(tmp_path / "shared.pt")
    with pytest.raises(ckpt_lib.CheckpointError, match="safe load refuses"):
        train(load_config(tiny_overrides(f"init_from={path}")))
    assert not (tmp_path / "PWNED").exists()


@pytest.mark.parametrize("part", ckpt_lib.CHECKPOINT_PARTS)
def test_an_incomplete_checkpoint_gets_one_line_naming_the_part(tmp_path, capsys, part):
    path = tmp_path / "checkpoint.pt"
    state = _state(3)
    del state[part]
    if part == "counters":  # not a checkpoint of ours at all
        torch.save(state, path)
        needle = "not a marl-manip checkpoint"
    else:
        ckpt_lib.save_checkpoint(state, path)
        needle = f"no {part!r} in {str(path)!r}; expected a checkpoint written by marl-manip train"
    assert main(["eval", f"checkpoint={path}"]) == 2
    err = capsys.readouterr().err.strip()
    assert needle in err and "\n" not in err, err


def test_resume_needs_the_optimizer_and_rng_too(tmp_path):
    path = tmp_path / "checkpoint.pt"
    state = _state(3)
    del state["optimizer"]
    ckpt_lib.save_checkpoint(state, path)
    with pytest.raises(ckpt_lib.CheckpointError, match="no 'optimizer' in"):
        ckpt_lib.load_resume_checkpoint(path)


@pytest.mark.parametrize(
    "value,name",
    [
        (np.zeros(3), "numpy.ndarray"),
        (TensorDict({"a": torch.zeros(2)}, batch_size=[2]), "TensorDict"),
        ({"nested": [1, object()]}, "builtins.object"),
    ],
)
def test_a_state_that_would_not_load_safely_is_never_written(tmp_path, value, name):
    path = tmp_path / "checkpoint.pt"
    with pytest.raises(TypeError, match=rf"state\['extra'\].* is a .*{name}"):
        ckpt_lib.save_checkpoint(_state(1, extra=value), path)
    assert not path.exists() and list(tmp_path.iterdir()) == []


def test_a_trained_checkpoint_loads_weights_only_and_round_trips_bit_exact(
    tiny_trained_run, tmp_path
):
    path = Path(tiny_trained_run["checkpoint"])
    state = torch.load(path, map_location="cpu", weights_only=True)  # no allow-list needed
    assert state["format"] == ckpt_lib.CHECKPOINT_FORMAT
    ckpt_lib.save_checkpoint(ckpt_lib.load_checkpoint(path), tmp_path / "again.pt")
    again = torch.load(tmp_path / "again.pt", weights_only=True)
    _assert_identical(again, state)


def test_checkpoint_grows_with_the_data_not_the_capacity(tiny_trained_run):
    state = ckpt_lib.load_checkpoint(tiny_trained_run["checkpoint"])
    storage = state["replay"]["_storage"]
    assert state["config"]["replay"]["capacity"] >= 100_000
    assert {len(v) for v in storage["_storage"].values()} == {storage["_len"]}
    assert Path(tiny_trained_run["checkpoint"]).stat().st_size < 2_000_000


def _assert_identical(a, b, where="state") -> None:
    if isinstance(a, torch.Tensor):
        assert a.dtype == b.dtype and a.shape == b.shape and torch.equal(a, b), where
    elif isinstance(a, dict):
        assert list(a) == list(b), where
        for key in a:
            _assert_identical(a[key], b[key], f"{where}[{key!r}]")
    elif isinstance(a, list | tuple):
        assert type(a) is type(b) and len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _assert_identical(x, y, f"{where}[{i}]")
    else:
        assert a == b, f"{where}: {a!r} != {b!r}"


def test_legacy_checkpoint_is_converted_on_load_safely(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    unsafe = set(torch.serialization.get_unsafe_globals_in_checkpoint(LEGACY))
    assert unsafe and unsafe <= set(ckpt_lib.LEGACY_GLOBALS), unsafe
    with pytest.warns(ckpt_lib.LegacyCheckpointWarning, match="convert-checkpoint"):
        state = ckpt_lib.load_checkpoint(LEGACY, ckpt_lib.RESUME_PARTS)
    ckpt_lib.check_plain(state)
    assert state["format"] == ckpt_lib.CHECKPOINT_FORMAT
    ckpt_lib.set_rng_state(state["rng"])  # the generator state converted to the current form
    assert np.random.get_state()[2] == state["rng"]["numpy"]["pos"]


def test_convert_checkpoint_rewrites_a_run_directory_in_the_current_format(tmp_path, capsys):
    run = tmp_path / "run"
    run.mkdir()
    for name in ("checkpoint.pt", "checkpoint.prev.pt"):
        shutil.copy(LEGACY, run / name)
    assert main(["convert-checkpoint", str(run)]) == 0
    assert capsys.readouterr().out.split() == [
        str(run / "checkpoint.pt"),
        str(run / "checkpoint.prev.pt"),
    ]
    for name in ("checkpoint.pt", "checkpoint.prev.pt"):
        state = torch.load(run / name, weights_only=True)
        assert state["format"] == ckpt_lib.CHECKPOINT_FORMAT
    assert sorted(p.name for p in run.iterdir()) == ["checkpoint.prev.pt", "checkpoint.pt"]


def test_a_legacy_checkpoint_evaluates_and_resumes(tmp_path, capsys):
    with pytest.warns(ckpt_lib.LegacyCheckpointWarning):
        legacy = ckpt_lib.load_checkpoint(LEGACY)
    assert main(["eval", f"checkpoint={LEGACY}", "episodes=2"]) == 0
    assert json.loads(capsys.readouterr().out)["episodes"] == 2
    run = tmp_path / "run"
    run.mkdir()
    shutil.copy(LEGACY, run / "checkpoint.pt")
    (run / "config.json").write_text(json.dumps({**legacy["config"], "run_dir": str(run)}))
    cfg = merge_config(legacy["config"], [f"run_dir={run}", "resume=true", "episodes=20"])
    with pytest.warns(ckpt_lib.LegacyCheckpointWarning):
        summary = train(cfg)
    assert summary["episodes"] >= 20 and summary["updates"] > legacy["counters"]["updates"]
    assert torch.load(run / "checkpoint.pt", weights_only=True)["format"] == 2


def test_every_torch_load_in_the_package_and_benchmarks_is_weights_only():
    root = Path(__file__).resolve().parents[2]
    calls = []
    for folder in ("marl_manip", "benchmarks", "examples"):
        for file in sorted((root / folder).rglob("*.py")):
            text = file.read_text()
            calls += [(file.name, m.group(1)) for m in re.finditer(r"torch\.load\(([^)]*)\)", text)]
    assert calls, "no torch.load found: the scan is broken"
    unsafe = [(name, args) for name, args in calls if "weights_only=True" not in args]
    assert not unsafe, f"torch.load without weights_only=True: {unsafe}"

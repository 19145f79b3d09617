"""Read an offline wandb run back from its ``run-<id>.wandb`` file, as ``wandb sync`` would.

The file is wandb's transaction log: a 7-byte header (``:W&B``, magic ``0xBEE1``, version 0), then
LevelDB-log records in 32 KiB blocks (``crc32 <I, length <H, type <B`` then the data; a record
longer than its block is split FIRST, MIDDLE..., LAST), each a ``wandb.proto`` ``Record``. The
wandb client writes it from its Go service and ships no Python reader; this one checks every CRC.
"""

from __future__ import annotations

import json
import struct
import time
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

from wandb.proto import wandb_internal_pb2

_BLOCK, _HEADER = 32 * 1024, 7
_FULL, _FIRST, _MIDDLE, _LAST = 1, 2, 3, 4
_FILE_HEADER = b":W&B" + struct.pack("<HB", 0xBEE1, 0)


def records(path: Path) -> Iterator[wandb_internal_pb2.Record]:
    data = Path(path).read_bytes()
    assert data[:_HEADER] == _FILE_HEADER, f"{path} is not a wandb transaction log"
    offset, parts = _HEADER, []
    while offset + _HEADER <= len(data):
        if _BLOCK - offset % _BLOCK < _HEADER:  # the block's tail is padding
            offset += _BLOCK - offset % _BLOCK
            continue
        crc, length, kind = struct.unpack_from("<IHB", data, offset)
        if (crc, length, kind) == (0, 0, 0):  # zero padding at the end
            break
        if offset + _HEADER + length > len(data):  # a record still being written
            break
        chunk = data[offset + _HEADER : offset + _HEADER + length]
        assert crc == zlib.crc32(chunk, zlib.crc32(bytes([kind]))), f"bad CRC at {offset}"
        offset += _HEADER + length
        parts.append(chunk)
        if kind in (_FULL, _LAST):
            record = wandb_internal_pb2.Record()
            record.ParseFromString(b"".join(parts))
            parts = []
            yield record


@dataclass
class OfflineRun:
    """What a dashboard would show of one offline run directory."""

    run_id: str
    name: str
    group: str
    job_type: str
    tags: list[str]
    notes: str
    history: list[dict] = field(default_factory=list)  # one dict per row, ``_step`` included


def finished_records(path: Path, timeout_s: float = 60.0) -> list[wandb_internal_pb2.Record]:
    """The records of ``path`` once its ``exit`` record (written when the run finishes) is in.

    ``wandb.finish`` hands the last records to wandb's service, which may write them after it
    returns on a loaded machine; this polls the file every 0.2 s for at most ``timeout_s``.
    """
    deadline = time.monotonic() + timeout_s
    while True:
        read = list(records(path))
        if any(r.WhichOneof("record_type") == "exit" for r in read):
            return read
        assert time.monotonic() < deadline, f"no exit record in {path} after {timeout_s} s"
        time.sleep(0.2)


def read_offline_run(run_dir: Path) -> OfflineRun:
    """The run record and the history rows of ``run_dir/run-<id>.wandb``, once it finished."""
    (path,) = Path(run_dir).glob("run-*.wandb")
    run, history = None, []
    for record in finished_records(path):
        kind = record.WhichOneof("record_type")
        if kind == "run":
            r = record.run
            run = OfflineRun(
                r.run_id, r.display_name, r.run_group, r.job_type, list(r.tags), r.notes
            )
        elif kind == "history":
            row = {}
            for item in record.history.item:  # media as nested keys: ["eval/video", "path"]
                *outer, key = [item.key] if item.key else list(item.nested_key)
                node = row
                for name in outer:
                    node = node.setdefault(name, {})
                node[key] = json.loads(item.value_json)
            history.append(row)
    assert run is not None, f"no run record in {path}"
    run.history = history
    return run

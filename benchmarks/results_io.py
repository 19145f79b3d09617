"""One way for every benchmark script to describe the machine and write its results file.

Each script writes ``benchmarks/results/<name>.json`` through :func:`write_results`, so every file
carries the same header: the command that wrote it (as typed, with its flags), the UTC time and
the machine, detected rather than typed. BENCHMARKS.md tables are read from these files.

Imports only the standard library, torch and (if installed) numba, so that scripts meant to run
on a bare GPU machine can use it.
"""

from __future__ import annotations

import datetime as _dt
import json
import os
import platform
import sys
from pathlib import Path
from typing import Any

RESULTS_DIR = Path(__file__).resolve().parent / "results"
SCHEMA_KEYS = ("name", "command", "date", "machine", "results")


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def machine_info(device: str = "cpu") -> dict[str, Any]:
    """What ran the benchmark: CPU model, cores this process may use, memory, torch, GPU."""
    import torch

    info: dict[str, Any] = {
        "platform": platform.platform(),
        "python": platform.python_version(),
        "cpu": _cpu_model(),
        "cores": len(os.sched_getaffinity(0))
        if hasattr(os, "sched_getaffinity")
        else os.cpu_count(),
        "torch": torch.__version__,
        "torch_threads": torch.get_num_threads(),
        "device": device,
    }
    try:
        pages, page_size = os.sysconf("SC_PHYS_PAGES"), os.sysconf("SC_PAGE_SIZE")
        info["memory_gib"] = round(pages * page_size / 2**30, 1)
    except (ValueError, OSError, AttributeError):
        pass
    if torch.cuda.is_available():
        info["gpu"] = torch.cuda.get_device_name(0)
    else:
        info["gpu"] = None
    return info


def command_line() -> str:
    """The command that is running, as a person would retype it from the repository root."""
    script = Path(sys.argv[0])
    try:
        script = script.resolve().relative_to(Path.cwd())
    except ValueError:
        pass
    return " ".join(["python", str(script), *sys.argv[1:]])


def write_results(
    name: str,
    results: Any,
    *,
    device: str = "cpu",
    out_dir: str | os.PathLike | None = None,
    **extra: Any,
) -> Path:
    """Write ``<out_dir>/<name>.json`` atomically and return its path.

    The file holds ``name``, ``command``, ``date`` (UTC, ISO 8601), ``machine``
    (:func:`machine_info`) and ``results`` (whatever the script measured), plus any ``extra``
    top-level fields (the script's settings, say).
    """
    out = Path(out_dir) if out_dir is not None else RESULTS_DIR
    out.mkdir(parents=True, exist_ok=True)
    payload = {
        "name": name,
        "command": command_line(),
        "date": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "machine": machine_info(device),
        **extra,
        "results": results,
    }
    path = out / f"{name}.json"
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(payload, indent=1, default=str) + "\n")
    os.replace(tmp, path)
    return path


def read_results(path: str | os.PathLike) -> dict[str, Any]:
    """Read a results file and check it has the header :func:`write_results` writes."""
    payload = json.loads(Path(path).read_text())
    missing = [k for k in SCHEMA_KEYS if k not in payload]
    if missing:
        raise ValueError(f"{path}: results file lacks {missing}; expected keys {list(SCHEMA_KEYS)}")
    return payload

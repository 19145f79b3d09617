"""Run the speed benchmarks, one after the other (``make bench``); each writes its results file.

The learning experiments (``paper_reproduction.py``, ``ablation.py``, ``scaling.py``) are run on
their own: see ``BENCHMARKS.md``.

    python benchmarks/run_all.py                          # full runs -> benchmarks/results/
    python benchmarks/run_all.py --quick                  # smoke runs
    python benchmarks/run_all.py --quick --out-dir /tmp/bench --only learner_step.py

Every other flag (``--quick``, ``--out-dir DIR``) is passed to each script. After each script the
results file it should have written (``<out-dir>/<name>.json``) is read back with
``results_io.read_results``; a missing or malformed file counts as a failure.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from results_io import RESULTS_DIR, read_results  # noqa: E402

# script -> the results file it writes (by default)
SPEED_BENCHMARKS = {
    "env_throughput.py": "env_throughput",
    "nash_throughput.py": "nash_throughput",
    "learner_step.py": "learner_step",
    "learner_update.py": "learner_update",
}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--out-dir", default=None, help="results folder (default benchmarks/results)"
    )
    parser.add_argument("--only", nargs="+", choices=sorted(SPEED_BENCHMARKS), default=None)
    args, extra = parser.parse_known_args()
    if args.out_dir is not None:
        extra = [*extra, "--out-dir", args.out_dir]
    out = Path(args.out_dir) if args.out_dir is not None else RESULTS_DIR
    failed = []
    for name in args.only or SPEED_BENCHMARKS:
        print(f"\n=== {name} {' '.join(extra)}", flush=True)
        if subprocess.run([sys.executable, str(HERE / name), *extra]).returncode != 0:
            failed.append(name)
            continue
        try:
            read_results(out / f"{SPEED_BENCHMARKS[name]}.json")
        except (OSError, ValueError) as err:
            print(f"{name}: no valid results file ({err})", file=sys.stderr)
            failed.append(name)
    if failed:
        print(f"failed: {failed}", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())

"""Run the speed benchmarks, one after the other (``make bench``).

The learning experiments (``paper_reproduction.py``, ``scaling.py``) are run on their own: see
``BENCHMARKS.md``.

    python benchmarks/run_all.py            # full runs
    python benchmarks/run_all.py --quick    # smoke runs
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
SPEED_BENCHMARKS = ("env_throughput.py", "nash_throughput.py", "learner_step.py")


def main() -> int:
    extra = sys.argv[1:]
    scripts = [HERE / name for name in SPEED_BENCHMARKS]
    failed = []
    for script in scripts:
        print(f"\n=== {script.name} {' '.join(extra)}", flush=True)
        if subprocess.run([sys.executable, str(script), *extra]).returncode != 0:
            failed.append(script.name)
    if failed:
        print(f"failed: {failed}", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())

"""Wall time of the first ``cloudapc-market compete`` on a fresh ledger (which admits every
vendor: the conformance kit's hard checks) against the second on that ledger (docs/benchmarks.md).

    python benchmarks/first_compete.py [--repeat N] [-- COMPETE ARGS...]

Each repetition makes a fresh ledger in a temporary folder and runs the command twice on it,
first then second, so the two arms share the machine's drift; the figures are medians over the
repetitions, and the ratio is first / second of the medians.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def run(args: list[str], ledger: Path) -> float:
    env = {**os.environ, "CLOUDAPC_LEDGER": str(ledger)}
    t0 = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "cloudapc.cli", "compete", *args], env=env,
                          capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if done.returncode != 0:
        raise SystemExit(f"compete failed ({done.returncode}): {done.stderr[-2000:]}")
    if "not run:" in done.stdout:  # a vendor refused: the second run would check it again
        raise SystemExit(f"a vendor was refused, the comparison is void:\n{done.stdout}")
    return wall


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--json", metavar="FILE")
    p.add_argument("compete_args", nargs="*", help="after --: passed to compete")
    args = p.parse_args()
    first: list[float] = []
    second: list[float] = []
    for i in range(args.repeat):
        with tempfile.TemporaryDirectory(prefix="cloudapc-bench-") as tmp:
            ledger = Path(tmp) / "ledger.db"
            first.append(run(args.compete_args, ledger))
            second.append(run(args.compete_args, ledger))
        print(f"repetition {i + 1}: first {first[-1]:.1f} s, second {second[-1]:.1f} s",
              flush=True)
    f, s = statistics.median(first), statistics.median(second)
    print(f"median of {args.repeat}: first {f:.1f} s, second {s:.1f} s, ratio {f / s:.2f}")
    if args.json:
        Path(args.json).write_text(json.dumps({"first_s": first, "second_s": second,
                                               "first_median_s": f, "second_median_s": s,
                                               "ratio": f / s}, indent=2))


if __name__ == "__main__":
    main()

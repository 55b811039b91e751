"""Wall time of a full conformance-kit run on each reference vendor (docs/benchmarks.md).

    python benchmarks/conformance_kit.py [--repeat N]

Each repetition runs the whole kit once per vendor, one vendor at a time, as
``cloudapc-conformance NAME`` does; the figures are medians over the repetitions.
"""

from __future__ import annotations

import argparse
import statistics
import time

from cloudapc.conformance import resolve, run_kit


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--vendors", default="local-pi,inverse,lmpc,nmpc")
    args = p.parse_args()
    walls: dict[str, list[float]] = {}
    per_check: dict[str, dict[str, list[float]]] = {}
    for _ in range(args.repeat):
        for name in args.vendors.split(","):
            t0 = time.perf_counter()
            report = run_kit(resolve(name))
            walls.setdefault(name, []).append(time.perf_counter() - t0)
            assert report.ok, report.as_json()
            for r in report.results:
                per_check.setdefault(name, {}).setdefault(r.check, []).append(r.seconds)
    for name, w in walls.items():
        slowest = sorted(per_check[name].items(), key=lambda kv: -statistics.median(kv[1]))[:3]
        print(f"{name:9s} full kit median {statistics.median(w):5.1f} s  (runs: "
              f"{', '.join(f'{v:.1f}' for v in w)}); slowest checks: "
              + ", ".join(f"{c} {statistics.median(v):.1f} s" for c, v in slowest))


if __name__ == "__main__":
    main()

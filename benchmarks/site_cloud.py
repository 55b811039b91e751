"""What a sample costs with the site and the cloud as processes of their own, in real time
(docs/benchmarks.md, docs/deployment.md): the plant served at ``--speed`` times real time, the
cloud (``serve``) with the installed reference vendors sandboxed, and the site process, over
``--hours`` of the case study.

    python benchmarks/site_cloud.py [--speed 72] [--hours 1.0]

Prints, from the site's own record: the site-to-cloud round trip per sample (report out, move
in), the OPC UA read and write, the site's busy time from seeing a sample to its move written,
each as median and p99 and as a share of the sample time, and the samples the plant got no move
in. Wall-clock figures: they depend on the machine and its load; run it on a quiet machine.
"""

from __future__ import annotations

import json
import statistics
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "site"))

from site_processes import (  # noqa: E402
    cloud,
    finished,
    keys,
    plant,
    short_case_study,
    site,
    stop,
)


def _stats(label: str, values: list[float], period_s: float) -> str:
    ordered = sorted(values)
    med, p99 = statistics.median(ordered), ordered[int(0.99 * (len(ordered) - 1))]
    return (f"| {label} | {1e3 * med:.2f} | {1e3 * p99:.2f} | {100 * med / period_s:.1f} % "
            f"| {100 * p99 / period_s:.1f} % |")


def main(argv: list[str]) -> None:
    speed = float(argv[argv.index("--speed") + 1]) if "--speed" in argv else 72.0
    hours = float(argv[argv.index("--hours") + 1]) if "--hours" in argv else 1.0
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        scenario = short_case_study(tmp, hours)
        ops = keys(tmp / "ops", "tank")
        plant_proc, plant_url = plant("--scenario", str(scenario), "--speed", f"{speed:g}")
        cloud_proc, cloud_url = cloud(ops, tmp / "ledger.db", ["tank"], "--scenario",
                                      str(scenario), log=tmp / "cloud.log")
        try:
            out = tmp / "tank.json"
            record = finished(site(ops, "tank", plant_url, cloud_url, out, "--scenario",
                                   str(scenario)), out, 3600)
        finally:
            stop(cloud_proc, plant_proc)
    period = record["period_s"]
    print(json.dumps({"line": record["line"]}))
    print(f"{len(record['active'])} samples of {period * 1e3:g} ms; the plant got no move in "
          f"{record['late']}; the site found it gone past {len(record['behind'])} times")
    print("| per sample | median ms | p99 ms | median, of the sample | p99, of the sample |")
    print("|---|---|---|---|---|")
    print(_stats("site to cloud and back (report, move)",
                 [x / 1e9 for x in record["round_ns"]], period))
    print(_stats("OPC UA read (every node)", [x / 1e9 for x in record["read_ns"]], period))
    print(_stats("OPC UA write (the move)", [x / 1e9 for x in record["write_ns"]], period))
    print(_stats("site busy: sample seen to move written", record["busy_s"][1:], period))


if __name__ == "__main__":
    main(sys.argv[1:])

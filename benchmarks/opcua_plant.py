"""What a sample costs through the plant on OPC UA (docs/benchmarks.md, docs/deployment.md):
the site's three requests a sample (read every node, write the move, Step) to a stepped
``plant serve`` in another process, against the same sample on the plant simulated in process,
interleaved in rounds so that both see the same machine.

    python benchmarks/opcua_plant.py [--rounds 5] [--samples 200]

Prints the median per sample of each way and their ratio (the moves are the nominal inputs, so
both plants follow the same path). Wall-clock figures: they depend on the machine and its load.
"""

from __future__ import annotations

import socket
import statistics
import subprocess
import sys
import time
from pathlib import Path

from cloudapc.scenarios import load_scenario
from cloudapc.site import simulated
from cloudapc.site.opcua import OpcUaGateway

ROOT = Path(__file__).resolve().parents[1]


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _per_sample(plant, n: int, u: list[float]) -> float:  # type: ignore[no-untyped-def]
    t0 = time.perf_counter()
    for k in range(n):
        plant.sense(k)
        plant.act(k, u)
        plant.truth()
    return (time.perf_counter() - t0) / n


def main(argv: list[str]) -> None:
    rounds = int(argv[argv.index("--rounds") + 1]) if "--rounds" in argv else 5
    n = int(argv[argv.index("--samples") + 1]) if "--samples" in argv else 200
    sc = load_scenario()
    u = sc.model.u_nominal.tolist()
    over, here = [], []
    for _ in range(rounds):
        port = _port()
        proc = subprocess.Popen([sys.executable, "-m", "cloudapc.cli", "plant", "serve",
                                 "--stepped", "--port", str(port)], cwd=ROOT, text=True,
                                stdout=subprocess.PIPE)
        try:
            assert proc.stdout is not None and "serving" in proc.stdout.readline()
            gw = OpcUaGateway(f"opc.tcp://127.0.0.1:{port}/cloudapc", sc.model, True)
            try:
                over.append(_per_sample(gw, n, u))
            finally:
                gw.close()
        finally:
            proc.terminate()
            proc.wait(timeout=30)
        here.append(_per_sample(simulated(sc.model, sc.true_plant, sc.disturbance_samples(),
                                          True, sc.faults), n, u))
    a, b = statistics.median(over), statistics.median(here)
    print(f"per sample, median of {rounds} rounds of {n}: OPC UA (stepped, another process) "
          f"{a * 1e3:.2f} ms, in process {b * 1e6:.1f} us, ratio {a / b:.0f}")


if __name__ == "__main__":
    main(sys.argv[1:])

"""The site's process carries no cloud inside it (issue 26): ``cloudapc-site`` (and
``cloudapc-market site``, the same code) imports nothing of the runtime, the market, the
sandbox, the ledger, the selector, the conformance kit, prediction or the cloud's end of the
link. Held on everything the site's module loads to run, in a fresh interpreter."""

from __future__ import annotations

import json
import subprocess
import sys

#: what may never be in the process that writes to a plant
FORBIDDEN = ("cloudapc.runtime", "cloudapc.market", "cloudapc.ledger", "cloudapc.selector",
             "cloudapc.conformance", "cloudapc.predict", "cloudapc.report",
             "cloudapc.link.listener", "cloudapc.cli.parser", "cloudapc.cli.common",
             "cloudapc.cli.serve", "sandbox", "sqlite_utils", "sqlite3")

LOADED = """
import json, sys
import cloudapc.cli.site as site
try:
    site.main(["--help"])
except SystemExit:
    pass
print(json.dumps(sorted(sys.modules)))
"""


def test_the_site_process_imports_no_cloud() -> None:
    done = subprocess.run([sys.executable, "-c", LOADED], capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0, done.stderr
    loaded = json.loads(done.stdout.strip().splitlines()[-1])
    assert "cloudapc.site.loop" in loaded and "cloudapc.link.site" in loaded
    bad = [m for m in loaded if any(m == f or m.startswith(f + ".") for f in FORBIDDEN)]
    assert bad == [], f"the site's process imports {bad}"


def test_cloudapc_site_is_the_site_command_of_cloudapc_market() -> None:
    own = subprocess.run([sys.executable, "-m", "cloudapc.cli.site", "--help"],
                         capture_output=True, text=True, timeout=120)
    via = subprocess.run([sys.executable, "-m", "cloudapc.cli", "site", "--help"],
                         capture_output=True, text=True, timeout=120)
    assert own.returncode == via.returncode == 0, own.stderr + via.stderr
    options = [line.split()[0] for line in own.stdout.splitlines() if line.strip()
               .startswith("--")]
    assert options and all(o in via.stdout for o in options)

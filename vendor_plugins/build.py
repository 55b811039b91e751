"""Build the three reference vendors' wheels and sign each with its demo key, as a vendor ships:
the wheels (and any requirement wheels not the platform's) go to OUT, ready for
``cloudapc-market install OUT/*.whl``.

    python vendor_plugins/build.py OUT

The demo keys' private halves are in this repository (demo_keys/README.md): the signatures
prove nothing about who wrote the code, only that it is what was built here. Signed for ten
years, as a vendor signs a release.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
from pathlib import Path

from cloudapc.market.shipping import sign
from cloudapc.market.signing import SigningError, load_private

HERE = Path(__file__).resolve().parent
VENDORS = ("inverse", "lmpc", "nmpc")
VALID_DAYS = 3650.0


def main(out: Path) -> int:
    with tempfile.TemporaryDirectory(prefix="cloudapc-reference-") as tmp:
        done = subprocess.run([sys.executable, "-m", "pip", "--disable-pip-version-check",
                               "wheel", "-q", "--no-deps", "-w", tmp,
                               *(str(HERE / v) for v in VENDORS)],
                              capture_output=True, text=True, timeout=1800)
        if done.returncode != 0:
            print(done.stderr.strip().splitlines()[-1], file=sys.stderr)
            return 1
        for v in VENDORS:
            keys = HERE / "demo_keys" / v
            (pub,) = keys.glob("*.pub.json")
            vendor = json.loads(pub.read_text())["vendor"]
            (wheel,) = Path(tmp).glob(f"cloudapc_vendor_{v}-*.whl")
            private = load_private(keys / pub.name.replace(".pub.json", ".key"))
            try:
                shipped = sign(wheel, private, vendor, VALID_DAYS, out=out)
            except SigningError as exc:
                print(f"vendor_plugins/build.py: {v}: {exc}", file=sys.stderr)
                return 1
            print(f"{shipped.wheel.name}: signed by {vendor!r} (demo key)")
    return 0


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit("usage: python vendor_plugins/build.py OUT")
    sys.exit(main(Path(sys.argv[1])))

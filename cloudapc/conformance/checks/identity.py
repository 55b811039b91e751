"""The check of who the plugin is: its signature against the trust store."""

from __future__ import annotations

from cloudapc.conformance.checks.base import CheckFailed, CheckSkipped, check
from cloudapc.conformance.harness import Harness


@check("hard", "the plugin's signature verifies against the trust store")
def check_signature(h: Harness) -> str:
    if h.target.plugin is None:
        raise CheckSkipped("the local PI is site code, not a signed plugin")
    if h.admission is None:
        raise CheckSkipped("no trust store given to check against")
    v = h.admission.check(h.target.plugin)
    if v.status == "unsigned":
        raise CheckSkipped("unsigned (development): the platform runs only signed plugins; "
                           "sign it before you ship (docs/vendor-guide.md)")
    if v.status != "verified":
        raise CheckFailed(f"signature refused: {v.reason}")
    return f"verified: key {v.key_id} of {v.vendor!r}"

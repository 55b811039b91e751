"""The conformance checks: small named functions, each an experiment through the production
sandbox and wire protocol on the kit run's real plant, the nominal model with a drawn input-gain
mismatch, every tick with the plugin's shadow observation beside the real one
(``harness.Harness``): what a plugin sees of a competition.

A check returns a line of what it measured when it passes, raises :class:`CheckFailed` with what
to fix when it does not, and :class:`CheckSkipped` with why when it does not apply. ``HARD``
checks are protocol or safety breaches (the platform refuses a vendor that fails one);
``ADVISORY`` ones are about control quality. docs/conformance.md lists every check and its
thresholds.

A check asks the harness for a ``fresh`` instance where what it proves needs one (it has seen
nothing but ``init``), and otherwise takes any healthy instance, which may carry on from the
previous passed check. ``starts`` says how many sandboxes a check starts in a full run where the
checks before it passed, so that the kit can start them ahead, in the background.

The checks are cut by what they prove: ``interface`` (metadata, init, the verbs, bounds,
determinism and latency: the protocol), ``closed_loop`` (handovers, stability, bandwidth,
offset and constraints: control on the plant) and ``identity`` (the signature); ``base`` holds
the registry and the helpers they share. They run in the order they are imported here.
"""

from cloudapc.conformance.checks import interface  # noqa: F401, I001 (registered in this order)
from cloudapc.conformance.checks import closed_loop  # noqa: F401
from cloudapc.conformance.checks import identity  # noqa: F401
from cloudapc.conformance.checks.base import CHECKS, Check, CheckFailed, CheckSkipped, Kind

__all__ = ["CHECKS", "Check", "CheckFailed", "CheckSkipped", "Kind"]

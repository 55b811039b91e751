"""The short scenario the fault tests inject into, and how they write a fault."""

from __future__ import annotations

#: the case study's first 1.5 h: a vendor drives from 0.5 h on
BASE = """
name = "faults"
duration_h = 1.5
horizon_h = 0.5
[mismatch]
q_w = 1.1
[disturbances]
rho_i = [[0.0, 1.50], [0.25, 1.60], [0.70, 1.52], [1.10, 1.66]]
"""


def fault(kind: str, signal: str | None, start: float = 0.7, end: float = 0.75,
          value: float | None = None) -> str:
    """One ``[[faults]]`` entry as TOML text."""
    lines = ["[[faults]]", f'kind = "{kind}"', f"start_h = {start}", f"end_h = {end}"]
    if signal is not None:
        lines.append(f'signal = "{signal}"')
    if value is not None:
        lines.append(f"value = {value}")
    return "\n" + "\n".join(lines) + "\n"

"""The seed's Fig. plant_svd: singular values of the scaled plant and disturbance models."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from cloudapc.analysis.controllability import Analysis  # noqa: E402

FIGURE_NAME = "singular_values.png"


def write_singular_values(a: Analysis, directory: Path) -> Path:
    """Write ``singular_values.png`` into ``directory`` (created if needed); returns its path.

    Plant ``sigma_max(G~)`` and ``sigma_min(G~)``, the disturbance's ``sigma_max(G~_d)``, the
    line at 1, and the frequency below which the disturbance needs control.
    """
    directory.mkdir(parents=True, exist_ok=True)
    unit, s = a.plant.time_unit, a.scaled
    fig, ax = plt.subplots(figsize=(8, 4.8))
    if s.sigma_plant.shape[1]:
        ax.loglog(a.omega, s.sigma_plant[:, 0], label=r"$\bar{\sigma}(\tilde{G}_p)$")
        ax.loglog(a.omega, s.sigma_plant[:, -1], label=r"$\underline{\sigma}(\tilde{G}_p)$")
    if s.sigma_disturbance.shape[1]:
        ax.loglog(a.omega, s.sigma_disturbance[:, 0], label=r"$\bar{\sigma}(\tilde{G}_d)$")
    ax.axhline(1.0, color="k", ls="--", lw=1, label="1")
    if s.disturbance_crossover is not None:
        w = s.disturbance_crossover
        ax.axvline(w, color="grey", ls=":", lw=1)
        ax.annotate(f"{w:.0f} rad/{unit}", (w, 1.0), textcoords="offset points",
                    xytext=(6, 8), fontsize="small")
    ax.set_xlabel(f"frequency [rad/{unit}]")
    ax.set_ylabel("singular value (scaled)")
    ax.set_title(f"{a.plant.title}: scaled plant and disturbance singular values")
    ax.grid(True, which="both", lw=0.3)
    ax.legend(loc="best")
    fig.tight_layout()
    path = directory / FIGURE_NAME
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path

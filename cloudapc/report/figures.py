"""The seed's figures as PNG: plant outputs and inputs, selected controller, disturbance, and
the outputs every controller produced on the selector's model (Figs. 10 to 14)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from cloudapc.runtime import Competition, RunResult  # noqa: E402


def _save(fig, path: Path) -> Path:  # type: ignore[no-untyped-def]
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_figures(c: Competition, directory: Path) -> list[Path]:
    """Write the figures into ``directory`` (created if needed); returns the files written."""
    directory.mkdir(parents=True, exist_ok=True)
    p = c.platform
    model = p.scenario.model
    unit = model.time_unit
    written = []

    fig, axes = plt.subplots(model.n_y, 1, sharex=True, figsize=(8, 2.6 * model.n_y))
    for ax, j, s in zip(np.atleast_1d(axes), range(model.n_y), model.outputs, strict=True):
        ax.plot(p.t, p.y[:, j], label="platform")
        ax.plot(p.t, p.r[:, j], "k--", lw=1, label="set-point")
        ax.set_ylabel(f"{s.name} [{s.unit}]")
        ax.legend(loc="best")
    np.atleast_1d(axes)[-1].set_xlabel(f"time [{unit}]")
    fig.suptitle("Plant outputs for platform control")
    written.append(_save(fig, directory / "outputs.png"))

    fig, axes = plt.subplots(model.n_u, 1, sharex=True, figsize=(8, 2.6 * model.n_u))
    for ax, j, s in zip(np.atleast_1d(axes), range(model.n_u), model.inputs, strict=True):
        ax.step(p.t[:-1], p.u[:, j], where="post")
        ax.set_ylabel(f"{s.name} [{s.unit}]")
    np.atleast_1d(axes)[-1].set_xlabel(f"time [{unit}]")
    fig.suptitle("Plant inputs for platform control")
    written.append(_save(fig, directory / "inputs.png"))

    fig, ax = plt.subplots(figsize=(8, 2.8))
    names = p.controllers
    level = [names.index(a) for a in p.active]
    ax.step(p.t[:-1], level, where="post")
    ax.set_yticks(range(len(names)), names)
    ax.set_xlabel(f"time [{unit}]")
    ax.set_title("Selected controller")
    written.append(_save(fig, directory / "selected.png"))

    fig, ax = plt.subplots(figsize=(8, 2.8))
    for j, s in enumerate(model.disturbances):
        ax.step(p.t[:-1], p.d[:, j], where="post", label=f"{s.name} [{s.unit}]")
    ax.set_xlabel(f"time [{unit}]")
    ax.legend(loc="best")
    ax.set_title("Disturbance")
    written.append(_save(fig, directory / "disturbance.png"))

    for j, s in enumerate(model.outputs):
        fig, ax = plt.subplots(figsize=(8, 3.2))
        for name, y in p.shadow_y.items():
            ax.plot(p.t, y[:, j], lw=1, label=name)
        ax.plot(p.t, p.r[:, j], "k--", lw=1, label="set-point")
        ax.set_xlabel(f"time [{unit}]")
        ax.set_ylabel(f"{s.name} [{s.unit}]")
        ax.set_title(f"{s.name} simulated by the platform (shadow loops)")
        ax.legend(loc="best", fontsize="small")
        written.append(_save(fig, directory / f"shadow_{s.name}.png"))
    if p.gains is not None and p.gains_std is not None:
        written.append(_calibration(p, directory))
    return written


def _calibration(p: RunResult, directory: Path) -> Path:
    """Each calibrated gain over time with its two-sigma band, against the true one."""
    model, sc = p.scenario.model, p.scenario
    true = sc.input_gains()
    fig, ax = plt.subplots(figsize=(8, 3.2))
    t = p.t[:-1]
    for j in model.uncertain_gains:
        g, sd = p.gains[:, j], p.gains_std[:, j]  # type: ignore[index]
        line = ax.plot(t, g, label=f"gain of {model.inputs[j].name}")[0]
        ax.fill_between(t, g - 2 * sd, g + 2 * sd, color=line.get_color(), alpha=0.2, lw=0)
        ax.axhline(true[j], color=line.get_color(), ls="--", lw=1)
    ax.set_xlabel(f"time [{model.time_unit}]")
    ax.set_ylabel("gain (dashed: the true plant's)")
    ax.set_title("The selector's model calibrated from plant data (band: 2 sigma)")
    ax.legend(loc="best")
    return _save(fig, directory / "calibration.png")

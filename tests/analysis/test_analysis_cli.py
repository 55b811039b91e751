"""``cloudapc-market analyze`` as a person runs it: a real subprocess, real files."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

CLI = [sys.executable, "-m", "cloudapc.cli"]


def _run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*CLI, *args], capture_output=True, text=True, timeout=300)


@pytest.fixture(scope="module")
def tables() -> str:
    p = _run("analyze")
    assert p.returncode == 0, p.stderr
    assert p.stderr == ""
    return p.stdout


@pytest.fixture(scope="module")
def report(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    plots = tmp_path_factory.mktemp("plots")
    p = _run("analyze", "--plant", "surge-tank", "--json", "--plot", str(plots))
    assert p.returncode == 0, p.stderr
    assert p.stderr.strip() == f"figure written to {plots / 'singular_values.png'}"
    data: dict[str, Any] = json.loads(p.stdout)
    data["_plots"] = str(plots)
    return data


def test_tables_print_every_figure_of_the_appendix(tables: str) -> None:
    for text in (
        "rank 2 of 2, controllable", "rank 2 of 2, observable",
        "-0.75", "-75",                                     # in C, O and the poles
        "Multivariable (invariant) zeros, finite: none",
        "85.71/s", "21.43/s", "60/(s+75)", "-60/(s+75)", "300/(s+75)",
        "290.5 (crossover)", "sigma_min(G~) at 0.01 rad/h: 0.9701",
        "below 290.5 rad/h: control is needed there",
        "constant over frequency", "perfect disturbance rejection is NOT possible",
        "the same at every frequency from 0.01 to 1e+04 rad/h",
        "at 1e+04 rad/h: [0.8, 0.2]; [0.2, 0.8]",
    ):
        assert text in tables, text
    rga = tables.split("Relative gain array")[1].split("Scaling")[0]
    assert "│ v   │ 0.8 │ 0.2 │" in rga and "│ rho │ 0.2 │ 0.8 │" in rga
    scaling = tables.split("Scaling, deviation form")[1].split("Scaled plant")[0]
    for row in (("v [m3]", "7", "the smaller side"), ("rho [t/m3]", "0.1", "the smaller side"),
                ("q_i [m3/h]", "600", "to the maximum"), ("q_w [m3/h]", "150", "to the minimum"),
                ("rho_i [t/m3]", "0.5", "the larger side")):
        line = next(ln for ln in scaling.splitlines() if row[0] in ln)
        cells = [c.strip() for c in line.split("│")]
        assert cells[5] == row[1] and cells[6] == row[2], line
    rejection = tables.split("G~^-1 G~_d at 0.01 rad/h")[1]
    assert [c.strip() for c in next(ln for ln in rejection.splitlines()
                                    if "q_i" in ln).split("│")][2:5] == ["1", "1", "1"]
    assert [c.strip() for c in next(ln for ln in rejection.splitlines()
                                    if "q_w" in ln).split("│")][2:5] == ["-4", "4", "4"]


def test_json_holds_the_appendix_figures(report: dict[str, Any]) -> None:
    assert report["controllable"] is True and report["observable"] is True
    assert report["controllability_rank"] == 2 and report["observability_rank"] == 2
    assert report["controllability_matrix"] == [[1, 1, 0, 0], [0.01, -0.04, -0.75, 3]]
    assert report["observability_matrix"] == [[1, 0], [0, 1], [0, 0], [0, -75]]
    assert report["poles"] == [{"re": 0, "im": 0}, {"re": -75, "im": 0}]
    assert report["eigenvectors"] == [[{"re": 1, "im": 0}, {"re": 0, "im": 0}],
                                      [{"re": 0, "im": 0}, {"re": 1, "im": 0}]]
    assert report["zeros"] == []
    np.testing.assert_allclose(report["rga"], [[0.8, 0.2], [0.2, 0.8]], atol=1e-9)
    np.testing.assert_allclose(report["rga_high"], [[0.8, 0.2], [0.2, 0.8]], atol=1e-9)
    assert report["rga_frequencies"] == pytest.approx([0.01, 1e4])
    np.testing.assert_allclose(report["ginv_gd"], [[1], [4]], atol=1e-9)
    np.testing.assert_allclose(report["ginv_gd_signed"], [[1], [-4]], atol=1e-9)
    assert report["ginv_gd_constant"] is True and report["perfect_rejection"] is False
    sc = report["scaling"]
    assert [s["factor"] for s in sc["outputs"]] == pytest.approx([7, 0.1])
    assert [s["factor"] for s in sc["inputs"]] == pytest.approx([600, 150])
    assert [s["side"] for s in sc["inputs"]] == ["up", "down"]
    assert [s["factor"] for s in sc["disturbances"]] == pytest.approx([0.5])
    assert report["scaled_plant"] == [["85.71/s", "21.43/s"], ["60/(s+75)", "-60/(s+75)"]]
    assert report["scaled_disturbance"] == [["0"], ["300/(s+75)"]]
    assert report["disturbance_crossover"] == pytest.approx(290.4737509655563)
    assert report["plant_sigma_min_low"] == pytest.approx(0.970142, abs=1e-6)
    low = report["singular_values"][0]
    assert low["omega"] == pytest.approx(0.01)
    assert low["disturbance"] == pytest.approx([4.0], rel=1e-6)


def test_plot_is_a_png(report: dict[str, Any]) -> None:
    files = list(Path(report["_plots"]).iterdir())
    assert [f.name for f in files] == ["singular_values.png"]
    data = files[0].read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000


def test_literal_scaling_on_the_command_line() -> None:
    p = _run("analyze", "--scaling", "literal", "--json")
    assert p.returncode == 0, p.stderr
    data = json.loads(p.stdout)
    assert data["scaling"]["rule"] == "literal"
    assert data["scaled_plant"][0][0] == "42.86/s"
    np.testing.assert_allclose(data["ginv_gd"], [[2], [4]], atol=1e-9)


def test_unknown_plant_is_one_line(tmp_path: Path) -> None:
    p = _run("analyze", "--plant", "boiler", "--plot", str(tmp_path / "never"))
    assert p.returncode == 2, p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in p.stderr
    assert lines[0] == ("cloudapc-market: error: unknown plant 'boiler'; known plants: "
                        "surge-tank")
    assert p.stdout == ""
    assert not (tmp_path / "never").exists()  # nothing made before the plant is known


def test_unwritable_plot_folder_is_one_line(tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("x")
    p = _run("analyze", "--plot", str(blocker / "sub"))
    assert p.returncode == 2
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("cloudapc-market: error: --plot ")

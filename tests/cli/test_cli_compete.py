"""``cloudapc-market`` as a person runs it: a real subprocess, real files, one-line errors."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

CLI = [sys.executable, "-m", "cloudapc.cli"]


def _run(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*CLI, *args], capture_output=True, text=True, timeout=300, cwd=cwd)


def _one_line_error(p: subprocess.CompletedProcess[str], *needles: str) -> None:
    assert p.returncode == 2, p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1, p.stderr
    assert lines[0].startswith("cloudapc-market: error: ")
    assert "Traceback" not in p.stderr
    for n in needles:
        assert n in lines[0], lines[0]


def test_compete_writes_report_and_figures(tmp_path: Path, data_dir: Path) -> None:
    out = tmp_path / "report.json"
    plots = tmp_path / "figs"
    p = _run("compete", "--scenario", str(data_dir / "short.toml"), "--json", str(out),
             "--plot", str(plots))
    assert p.returncode == 0, p.stderr
    assert "Table 2" in p.stdout and "Table 3" in p.stdout
    report = json.loads(out.read_text())
    assert report["scenario"] == "short"
    plat = report["platform"]
    assert set(plat["sse"]) == {"v", "rho"}
    assert plat["sse_total"] == pytest.approx(1e-3 * plat["sse"]["v"] + plat["sse"]["rho"])
    assert len(plat["selected"]) == 2 and plat["selected"][0] == "local-pi"
    assert set(plat["max_move"]) == {"q_i", "q_w"}
    assert max(plat["max_move"].values()) <= 100.0 + 1e-9
    assert plat["violations"] == 0 and plat["faults"] == 0
    assert set(report["alone"]) == {"local-pi", "inverse", "lmpc", "nmpc"}
    for r in report["alone"].values():
        assert set(r["sse"]) == {"v", "rho"} and "sse_total" in r
    h0 = report["horizons"][0]
    assert (h0["index"], h0["start_h"], h0["end_h"], h0["active"]) == (0, 0.0, 0.5, "local-pi")
    assert set(h0["scores"]) == {"local-pi", "inverse", "lmpc", "nmpc"}
    assert h0["winner"] == min(h0["scores"], key=h0["scores"].get)
    pngs = sorted(f.name for f in plots.glob("*.png"))
    assert pngs == ["disturbance.png", "inputs.png", "outputs.png", "selected.png",
                    "shadow_rho.png", "shadow_v.png"]
    assert all((plots / f).stat().st_size > 5000 for f in pngs)


def test_no_alone_skips_the_alone_runs(tmp_path: Path, data_dir: Path) -> None:
    out = tmp_path / "r.json"
    p = _run("compete", "--scenario", str(data_dir / "short.toml"), "--no-alone",
             "--controllers", "inverse", "--json", str(out))
    assert p.returncode == 0, p.stderr
    report = json.loads(out.read_text())
    assert report["alone"] == {}
    assert report["controllers"] == ["local-pi", "inverse"]


def test_missing_scenario(tmp_path: Path) -> None:
    _one_line_error(_run("compete", "--scenario", str(tmp_path / "nope.toml")),
                    "no such scenario file")


@pytest.mark.parametrize(("text", "needle"), [
    ("name = 'x'\nduration_h = 1.0\nhorizon_h = 0.5\nbogus = 3\n", "bogus: unknown key"),
    ("name = 'x'\nduration_h = 1.0\nhorizon_h = 0.5\n[disturbances]\n"
     "rho_i = [[0.0, 1.5], [0.8, 1.6], [0.4, 1.5]]\n", "not sorted in time"),
    ("name = 'x'\nduration_h = 1.0\nhorizon_h = 0.5\n[setpoints]\nrho = [[0.0, 1.7]]\n",
     "outside the plant's bounds"),
    ("name = 'x'\nplant = 'boiler'\nduration_h = 1.0\nhorizon_h = 0.5\n", "unknown plant"),
    ("name = 'x'\nduration_h = 1.0\nhorizon_h = [\n", "not valid TOML"),
])
def test_malformed_scenario(tmp_path: Path, text: str, needle: str) -> None:
    f = tmp_path / "bad.toml"
    f.write_text(text)
    _one_line_error(_run("compete", "--scenario", str(f)), str(f), needle)


def test_unknown_controller(data_dir: Path) -> None:
    _one_line_error(_run("compete", "--scenario", str(data_dir / "short.toml"),
                         "--controllers", "inverse,oracle"), "'oracle'", "installed: inverse")


def test_unwritable_json_path(tmp_path: Path) -> None:
    if os.geteuid() == 0:  # root writes through permissions; /proc refuses even root
        target = Path("/proc/cloudapc-report.json")
    else:
        locked = tmp_path / "locked"
        locked.mkdir(mode=0o500)
        target = locked / "r.json"
    _one_line_error(_run("compete", "--json", str(target)), "not writable")


def test_json_path_in_a_missing_folder(tmp_path: Path) -> None:
    _one_line_error(_run("compete", "--json", str(tmp_path / "no" / "r.json")),
                    "does not exist")


def test_json_path_that_is_a_folder(tmp_path: Path) -> None:
    _one_line_error(_run("compete", "--json", str(tmp_path)), "is a directory")


def test_plot_path_that_is_a_file(tmp_path: Path) -> None:
    f = tmp_path / "file"
    f.write_text("")
    _one_line_error(_run("compete", "--plot", str(f / "sub")), "cannot be created")


def test_bench_reports_every_controller(tmp_path: Path, data_dir: Path) -> None:
    out = tmp_path / "bench.json"
    p = _run("bench", "--scenario", str(data_dir / "short.toml"), "--repeat", "1", "--json",
             str(out))
    assert p.returncode == 0, p.stderr
    result = json.loads(out.read_text())
    names = [r["controller"] for r in result["controllers"]]
    assert names == ["local-pi", "inverse", "lmpc", "nmpc"]
    for r in result["controllers"]:
        assert 0 < r["in_process_median_ms"] <= r["in_process_p99_ms"]
        assert 0 < r["sandboxed_median_ms"] <= r["sandboxed_p99_ms"]
        assert r["hosting"] == ("site" if r["controller"] == "local-pi" else "sandboxed")
    assert 0 < result["echo_round_trip_median_ms"] <= result["echo_round_trip_p99_ms"]
    walls = result["compete_wall_s_median"]
    assert walls["in-process"] > 0 and walls["sandboxed"] > 0
    assert result["sandboxed_over_in_process"] == pytest.approx(
        walls["sandboxed"] / walls["in-process"])


def test_compete_records_the_run_and_the_ledger_commands_read_it(tmp_path: Path,
                                                                 data_dir: Path) -> None:
    ledger = tmp_path / "ledger.db"
    report = tmp_path / "r.json"
    p = _run("compete", "--scenario", str(data_dir / "short.toml"), "--no-alone", "--ledger",
             str(ledger), "--json", str(report))
    assert p.returncode == 0, p.stderr
    assert f"ledger: run 1 recorded in {ledger}" in " ".join(p.stdout.split())
    assert json.loads(report.read_text())["ledger_run"] == 1

    p = _run("ratings", "--ledger", str(ledger), "--json")
    assert p.returncode == 0, p.stderr
    ratings = json.loads(p.stdout)
    assert {r["vendor"] for r in ratings} == {"local-pi", "inverse", "lmpc", "nmpc"}
    for r in ratings:
        assert {"vendor", "rating", "horizons_active", "violations", "faults"} <= set(r)
        assert 0 < r["rating"] < 1
    assert [r["rating"] for r in ratings] == sorted((r["rating"] for r in ratings), reverse=True)
    assert "vendor ratings" in _run("ratings", "--ledger", str(ledger)).stdout

    p = _run("ledger", "show", "--ledger", str(ledger), "--json")
    assert p.returncode == 0, p.stderr
    view = json.loads(p.stdout)
    assert view["run"]["id"] == 1 and view["run"]["status"] == "finished"
    assert [h["index"] for h in view["horizons"]] == [0, 1]
    h0 = view["horizons"][0]
    assert h0["active"] == "local-pi" and set(h0["scores"]) == {"local-pi", "inverse", "lmpc",
                                                                 "nmpc"}
    assert h0["winner"] == min(h0["scores"], key=lambda n: h0["scores"][n]["total"])
    signatures = {v["name"]: v["signature_status"] for v in view["vendors"]}
    assert signatures == {"local-pi": "site", "inverse": "verified", "lmpc": "verified",
                          "nmpc": "verified"}
    table = _run("ledger", "show", "--ledger", str(ledger)).stdout
    assert "run 1: short" in table and "0 - 0.5" in table

    paid = json.loads(_run("ledger", "payments", "--ledger", str(ledger), "--json").stdout)
    winner = h0["winner"]
    assert [(t["vendor"], t["horizons"]) for t in paid["totals"]] == (
        [] if winner == "local-pi" else [(winner, 1)])

    p = _run("ledger", "verify", "--ledger", str(ledger))
    assert p.returncode == 0 and "intact" in p.stdout
    runs = json.loads(_run("ledger", "runs", "--ledger", str(ledger), "--json").stdout)
    assert [(r["id"], r["status"], r["horizons"]) for r in runs] == [(1, "finished", 2)]


def test_no_ledger_records_nothing(tmp_path: Path, data_dir: Path) -> None:
    ledger = tmp_path / "ledger.db"
    env = {**os.environ, "CLOUDAPC_LEDGER": str(ledger)}
    p = subprocess.run([*CLI, "compete", "--scenario", str(data_dir / "short.toml"),
                        "--no-alone", "--no-ledger", "--in-process"], capture_output=True,
                       text=True, timeout=300, env=env)
    assert p.returncode == 0, p.stderr
    assert not ledger.exists() and "ledger:" not in p.stdout


def test_ledger_show_of_an_unknown_run(tmp_path: Path, data_dir: Path) -> None:
    ledger = tmp_path / "ledger.db"
    assert _run("compete", "--scenario", str(data_dir / "short.toml"), "--no-alone",
                "--in-process", "--ledger", str(ledger)).returncode == 0
    _one_line_error(_run("ledger", "show", "--run", "7", "--ledger", str(ledger)),
                    "has no run 7", "runs: 1..1")

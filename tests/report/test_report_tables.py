"""The reports of a competition (``cloudapc/report``): the seed's Tables 2 and 3 as the terminal
shows them, the JSON report and the figures, each held to the run it reports (the case study,
computed once for the suite: tests/conftest.py)."""

from __future__ import annotations

import json
import math
from pathlib import Path

from rich.console import Console
from rich.table import Table

from cloudapc.report import report, table2, table3, write_figures
from cloudapc.runtime import Competition


def _rows(t: Table) -> list[list[str]]:
    """The table's cells as written (markup and all), row by row."""
    columns = [list(c.cells) for c in t.columns]
    return [[str(col[i]) for col in columns] for i in range(t.row_count)]


def _text(t: Table) -> str:
    console = Console(width=250, record=True, file=open("/dev/null", "w"))  # noqa: SIM115
    console.print(t)
    return console.export_text()


def test_table_2_has_the_platform_and_every_controller_alone_with_the_best_marked(
        case_study: Competition) -> None:
    c = case_study
    rows = _rows(table2(c))
    runs = [c.platform, *c.alone.values()]
    assert [r[0] for r in rows] == ["with platform", *(f"{n} alone" for n in c.alone)]
    best = min(r.sse_total for r in c.alone.values())
    for row, run in zip(rows, runs, strict=True):
        assert row[1:3] == [f"{v:.4g}" for v in run.sse]
        total = f"{run.sse_total:.4f}"
        marked = run is not c.platform and run.sse_total == best
        assert row[3] == (f"[bold green]{total}[/]" if marked else total)
    assert sum(row[3].startswith("[bold green]") for row in rows) >= 1
    text = _text(table2(c))
    assert "[bold" not in text and f"{c.platform.sse_total:.4f}" in text  # markup rendered


def test_table_3_marks_each_horizon_s_winner_and_the_oracle_under_it(
        case_study: Competition) -> None:
    p = case_study.platform
    rows = _rows(table3(case_study))
    live = [r for r in rows if r[1] != "[dim]oracle[/]"]
    assert len(live) == len(p.horizons) == 12
    for row, h in zip(live, p.horizons, strict=True):
        assert row[0] == f"{h.start:g} - {h.end:g}" and row[1] == h.active
        assert row[-1] == h.winner
        green = [name for name, cell in zip(p.controllers, row[2:-1], strict=True)
                 if cell.startswith("[bold green]")]
        assert green == [h.winner]
    oracle = [r for r in rows if r[1] == "[dim]oracle[/]"]
    assert len(oracle) == sum(h.oracle is not None for h in p.horizons)
    caption = table3(case_study).caption
    assert caption is not None and "regret" in str(caption)


def test_the_json_report_is_the_run_s_figures_and_strict_json(case_study: Competition) -> None:
    c = case_study
    out = report(c)
    text = json.dumps(out, allow_nan=False)  # a NaN anywhere would not be JSON
    back = json.loads(text)
    plat = back["platform"]
    assert math.isclose(plat["sse_total"], c.platform.sse_total, rel_tol=1e-12)
    assert plat["selected"] == c.platform.selected
    assert [h["winner"] for h in back["horizons"]] == [h.winner for h in c.platform.horizons]
    for h, rec in zip(back["horizons"], c.platform.horizons, strict=True):
        assert h["scores"] == {n: s.total for n, s in rec.scores.items()}
    assert set(back["alone"]) == set(c.alone)


def test_the_figures_are_written_as_png_files(case_study: Competition, tmp_path: Path) -> None:
    paths = write_figures(case_study, tmp_path)
    names = sorted(p.name for p in paths)
    assert names == ["disturbance.png", "inputs.png", "outputs.png", "selected.png",
                     "shadow_rho.png", "shadow_v.png"]
    for p in paths:
        data = p.read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 5000

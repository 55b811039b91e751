"""The analysis on the terminal: one rich table per step of the seed's appendix."""

from __future__ import annotations

from collections.abc import Sequence

from rich.columns import Columns
from rich.console import Group, RenderableType
from rich.markup import escape
from rich.table import Table
from rich.text import Text

from cloudapc.analysis.report import AnalysisReport, ComplexValue


def _g(v: float) -> str:
    return f"{v:.4g}"


def _z(z: ComplexValue) -> str:
    if z.im == 0:
        return _g(z.re)
    return f"{_g(z.re)} {'+' if z.im > 0 else '-'} {_g(abs(z.im))}j"


def _titled(title: str, body: RenderableType) -> Group:
    """A bold title line (rich markup) above ``body``: a table title would wrap to its width."""
    return Group(Text.from_markup(f"\n[bold]{title}[/]"), body)


def matrix_table(M: Sequence[Sequence[float | str]], rows: Sequence[str],
                 cols: Sequence[str]) -> Table:
    """A labelled matrix: ``rows`` name its rows, ``cols`` its columns."""
    t = Table()
    t.add_column("")
    for c in cols:
        t.add_column(escape(c), justify="right")
    for label, row in zip(rows, M, strict=True):
        t.add_row(escape(label), *(escape(v) if isinstance(v, str) else _g(v) for v in row))
    return t


def _verdict(ok: bool, yes: str, no: str) -> str:
    return f"[green]{yes}[/]" if ok else f"[red]{no}[/]"


def _power(k: int) -> str:
    return "" if k == 0 else "A" if k == 1 else f"A^{k}"


def _structure(r: AnalysisReport) -> list[RenderableType]:
    n_x = len(r.states)
    ctrb_cols = [f"{_power(k)}B {u}" for k in range(n_x) for u in r.inputs]
    obsv_rows = [f"{y}: C{_power(k)}" for k in range(n_x) for y in r.outputs]
    poles = Table()
    poles.add_column("pole", justify="right")
    for x in r.states:
        poles.add_column(escape(f"eigenvector {x}"), justify="right")
    for p, v in zip(r.poles, r.eigenvectors, strict=True):
        poles.add_row(_z(p), *(_z(e) for e in v))
    zeros = ", ".join(_z(z) for z in r.zeros) if r.zeros else "none"
    return [
        _titled(f"Controllability matrix [B AB ...]: rank {r.controllability_rank} of {n_x}, "
                + _verdict(r.controllable, "controllable", "NOT controllable"),
                matrix_table(r.controllability_matrix, r.states, ctrb_cols)),
        _titled(f"Observability matrix [C; CA; ...]: rank {r.observability_rank} of {n_x}, "
                + _verdict(r.observable, "observable", "NOT observable"),
                matrix_table(r.observability_matrix, obsv_rows, r.states)),
        _titled(f"Poles (eigenvalues of A, 1/{r.time_unit}) and right eigenvectors", poles),
        Text.from_markup(f"\n[bold]Multivariable (invariant) zeros[/], finite: {zeros}"),
    ]


def _rga(r: AnalysisReport) -> list[RenderableType]:
    lo, hi = r.rga_frequencies
    unit = f"rad/{r.time_unit}"
    same = ("the same at every frequency from " f"{_g(lo)} to {_g(hi)} {unit}"
            if r.rga_constant else "it varies with frequency")
    high = "; ".join("[" + ", ".join(_g(v) for v in row) + "]" for row in r.rga_high)
    notes = [f"  at {_g(hi)} {unit}: {high}"]
    if r.rga_max_imag > 1e-9:
        notes.append(f"  real parts shown; largest imaginary part {_g(r.rga_max_imag)}")
    return [_titled(f"Relative gain array at {_g(lo)} {unit}: {same}",
                    matrix_table(r.rga, r.outputs, r.inputs)),
            *(Text(n) for n in notes)]


def _scaling(r: AnalysisReport) -> Group:
    t = Table()
    for col in ("signal", "kind", "nominal", "range", "factor", "room taken"):
        t.add_column(col, justify="left" if col in ("signal", "kind", "room taken") else "right")
    for kind, signals in (("output D_y", r.scaling.outputs), ("input D_u", r.scaling.inputs),
                          ("disturbance D_d", r.scaling.disturbances)):
        for s in signals:
            side = {"up": "to the maximum", "down": "to the minimum",
                    "both": "the smaller side", "worst": "the larger side"}[s.side]
            t.add_row(escape(f"{s.name} [{s.unit}]"), kind, _g(s.nominal),
                      escape(f"[{_g(s.lo)}, {_g(s.hi)}]"), _g(s.factor), side)
    return _titled(f"Scaling, deviation form (rule: {r.scaling.rule})", t)


def _scaled(r: AnalysisReport) -> RenderableType:
    if r.scaled_plant is None or r.scaled_disturbance is None:
        return Text("\nScaled models: A is not diagonalisable; see the singular values")
    rows = [p + d for p, d in zip(r.scaled_plant, r.scaled_disturbance, strict=True)]
    cols = [f"G~ {u}" for u in r.inputs] + [f"G~_d {d}" for d in r.disturbances]
    return _titled("Scaled plant G~ = D_y^-1 G D_u and disturbance model G~_d = D_y^-1 G_d D_d",
                   matrix_table(rows, r.outputs, cols))


def _singular(r: AnalysisReport) -> list[RenderableType]:
    unit = f"rad/{r.time_unit}"
    t = Table()
    for col in (f"omega [{unit}]", "sigma_max(G~)", "sigma_min(G~)", "sigma_max(G~_d)"):
        t.add_column(escape(col), justify="right")
    for p in r.singular_values:
        label = _g(p.omega) + (" (crossover)" if p.omega == r.disturbance_crossover else "")
        t.add_row(label, _g(p.plant[0]) if p.plant else "-", _g(p.plant[-1]) if p.plant else "-",
                  _g(p.disturbance[0]) if p.disturbance else "-")
    notes = [f"  sigma_min(G~) at {_g(r.frequency_range[0])} {unit}: "
             f"{r.plant_sigma_min_low:.4f}"]
    if r.disturbance_crossover is not None:
        notes.append(f"  sigma_max(G~_d) >= 1 below {r.disturbance_crossover:.1f} {unit}: "
                     "control is needed there")
    elif r.disturbances:
        notes.append("  sigma_max(G~_d) does not fall through 1 on the grid")
    return [_titled("Singular values of the scaled models", t), *(Text(n) for n in notes)]


def _rejection(r: AnalysisReport) -> list[RenderableType]:
    t = Table()
    t.add_column("input")
    for d in r.disturbances:
        t.add_column(escape(f"{d} signed"), justify="right")
        t.add_column(escape(f"|{d}|"), justify="right")
        t.add_column(escape(f"max |{d}| over omega"), justify="right")
    for i, u in enumerate(r.inputs):
        cells = []
        for j in range(len(r.disturbances)):
            big = r.ginv_gd_max[i][j] >= 1
            cells += [_g(r.ginv_gd_signed[i][j]),
                      f"[red]{_g(r.ginv_gd[i][j])}[/]" if big else _g(r.ginv_gd[i][j]),
                      _g(r.ginv_gd_max[i][j])]
        t.add_row(escape(u), *cells)
    verdict = _verdict(r.perfect_rejection,
                       "perfect disturbance rejection within the input bounds is possible",
                       "perfect disturbance rejection is NOT possible (an element >= 1)")
    title = (f"G~^-1 G~_d at {_g(r.ginv_gd_frequency)} rad/{r.time_unit}"
             + (", constant over frequency" if r.ginv_gd_constant else ""))
    return [_titled(escape(title), t), Text.from_markup(f"  {verdict}")]


def analysis_view(r: AnalysisReport) -> Group:
    """Everything ``cloudapc-market analyze`` prints, in the appendix's order."""
    head = Text.from_markup(
        f"[bold]{escape(r.title)}[/] ({r.plant}), linearised at the nominal point: "
        f"x = ({', '.join(r.states)}), u = ({', '.join(r.inputs)}), "
        f"d = ({', '.join(r.disturbances)}), time in {r.time_unit}")
    ss = [_titled(name, matrix_table(M, r.states, cols))
          for name, M, cols in (("A", r.A, r.states), ("B", r.B, r.inputs),
                                ("G_d", r.G_d, r.disturbances))]
    parts: list[RenderableType] = [head, Columns(ss, padding=(0, 4)), *_structure(r), *_rga(r),
                                   _scaling(r), _scaled(r), *_singular(r), *_rejection(r)]
    return Group(*parts)

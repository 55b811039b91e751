"""Predictive selection: the controllers ranked in advance on a predetermined reference and
disturbance trace (the seed's "selected in advance in a predictive manner"), docs/predict.md."""

from cloudapc.predict.loop import PredictedHorizon, Prediction, Ranked, predict, simulate
from cloudapc.predict.report import horizons_table, ranking_table, report
from cloudapc.predict.trace import (
    PredictionPlan,
    TraceError,
    TraceFile,
    load_trace,
    parse_trace,
    plan_prediction,
    trace_of,
)

__all__ = [
    "PredictedHorizon", "Prediction", "PredictionPlan", "Ranked", "TraceError", "TraceFile",
    "horizons_table", "load_trace", "parse_trace", "plan_prediction", "predict", "ranking_table",
    "report", "simulate", "trace_of",
]

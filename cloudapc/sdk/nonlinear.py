"""CasADi helpers for vendors that use the plant's nonlinear model."""

from __future__ import annotations

import casadi as ca

from cloudapc.protocol import PlantSpec


def model_function(spec: PlantSpec) -> ca.Function:
    """The plant's ``f(x, u, d) -> xdot`` from the spec (the function the selector integrates)."""
    if spec.nonlinear.format != "casadi-serialized":
        raise ValueError(f"unsupported nonlinear model format {spec.nonlinear.format!r}")
    return ca.Function.deserialize(spec.nonlinear.function)


def rk4_function(f: ca.Function, dt: float, substeps: int = 1) -> ca.Function:
    """``F(x, u, d) -> x(k+1)``: RK4 over ``dt`` with ``u`` and ``d`` held, as a CasADi function."""
    x = ca.SX.sym("x", f.size1_in(0))
    u = ca.SX.sym("u", f.size1_in(1))
    d = ca.SX.sym("d", f.size1_in(2))
    h = dt / substeps
    xk = x
    for _ in range(substeps):
        k1 = f(xk, u, d)
        k2 = f(xk + 0.5 * h * k1, u, d)
        k3 = f(xk + 0.5 * h * k2, u, d)
        k4 = f(xk + h * k3, u, d)
        xk = xk + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    return ca.Function("F", [x, u, d], [xk], ["x", "u", "d"], ["x_next"])

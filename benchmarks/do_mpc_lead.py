"""The reference nmpc against do-mpc on the same NMPC problem, interleaved tick by tick.

    pip install do-mpc && python benchmarks/do_mpc_lead.py [--samples 250]

Both control the nominal surge tank (the seed's model, simulated by RK4 at the site's sample
time, every state measured) through the same set-point steps, each on its own copy of the plant,
and their ticks alternate in one loop, so both see the same machine. The problem is the seed's
G_c3 (section 4.2) as the reference vendor states it: the same RK4 prediction model, horizon of
30 samples, Q on the outputs, R on the moves, the MV bounds and the 100 m3/h rate limits hard,
the output bounds soft (Psi). do-mpc has no move blocking, so both are run without it (30 free
moves, ``N_c = 30, N_b = 1``); the reference nmpc as it ships (5 moves held 6 samples each) is
timed beside them.

- ``reference nmpc``: one real-time iteration a sample (the Jacobian along the shifted plan,
  one QP by DAQP), its Kalman observer in the loop (it converges to the measured state).
- ``do-mpc``: the full NLP each sample, IPOPT (MUMPS), warm-started from its last solution.

Printed: the median and p99 of each tick in ms, the ratio of the medians, IPOPT's iterations,
and each closed loop's Q-weighted SSE (the seed's index on the set-point error).
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings
from dataclasses import replace
from pathlib import Path

import casadi as ca
import numpy as np

from cloudapc.model import SURGE_TANK, rk4_step
from cloudapc.protocol import Observation
from cloudapc.runtime import scenario_spec
from cloudapc.scenarios import load_scenario
from cloudapc.sdk import model_function, rk4_function

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "vendor_plugins/nmpc/src"))
from cloudapc_vendor_nmpc import TUNING, NonlinearMPC  # noqa: E402


def setpoints(n: int, y0: np.ndarray) -> np.ndarray:
    """Steps in v and rho, within the soft bounds, every 0.2 h (100 samples)."""
    steps = [np.array([2.0, 0.03]), np.array([-3.0, -0.02]), np.array([1.0, 0.04])]
    return np.array([y0 + steps[(k // 100) % len(steps)] for k in range(n)])


def reference(blocked: bool) -> NonlinearMPC:
    """The vendor's controller; unblocked: its horizons set to 30 free moves."""
    controller = NonlinearMPC()
    if not blocked:
        tuning = replace(TUNING, N_c=30, N_b=1)
        controller.tuning = tuning  # type: ignore[misc]
    return controller


def do_mpc_controller(spec, x0: np.ndarray, u0: np.ndarray):  # type: ignore[no-untyped-def]
    with warnings.catch_warnings():  # its optional features (ONNX, PyTorch) and CasADi's
        warnings.simplefilter("ignore")  # numpy mode, said at import
        try:
            import do_mpc
        except ImportError:
            raise SystemExit("do_mpc_lead.py: do-mpc is not installed (pip install do-mpc)"
                             ) from None

    settings = TUNING.settings(spec)
    model = do_mpc.model.Model("discrete")
    x = model.set_variable("_x", "x", shape=(2, 1))
    model.set_variable("_x", "u_last", shape=(2, 1))  # the input applied last: rate limits
    u = model.set_variable("_u", "u", shape=(2, 1))
    model.set_variable("_tvp", "r", shape=(2, 1))  # the set-point, given each step
    step = rk4_function(model_function(spec), spec.dt)
    model.set_rhs("x", step(x, u, ca.DM(spec.linear.d0)))
    model.set_rhs("u_last", u)
    Q = ca.diag(ca.DM(settings.Q))
    model.setup()
    mpc = do_mpc.controller.MPC(model)
    mpc.settings.n_horizon = settings.N_p
    mpc.settings.t_step = spec.dt
    mpc.settings.store_full_solution = False
    mpc.settings.supress_ipopt_output()
    e = model.x["x"] - model.tvp["r"]
    mpc.set_objective(lterm=e.T @ Q @ e, mterm=e.T @ Q @ e)
    mpc.set_rterm(u=np.array(settings.R))
    lo = np.array([s.min for s in spec.inputs])
    hi = np.array([s.max for s in spec.inputs])
    mpc.bounds["lower", "_u", "u"] = lo
    mpc.bounds["upper", "_u", "u"] = hi
    du = np.array(spec.rate_limits)
    mpc.set_nl_cons("rate_up", model.u["u"] - model.x["u_last"], ub=du)
    mpc.set_nl_cons("rate_down", model.x["u_last"] - model.u["u"], ub=du)
    y_lo = np.array([s.min for s in spec.outputs])
    y_hi = np.array([s.max for s in spec.outputs])
    for i in range(2):
        mpc.set_nl_cons(f"y{i}_hi", model.x["x"][i], ub=y_hi[i], soft_constraint=True,
                        penalty_term_cons=settings.Psi[i])
        mpc.set_nl_cons(f"y{i}_lo", -model.x["x"][i], ub=-y_lo[i], soft_constraint=True,
                        penalty_term_cons=settings.Psi[i])
    template = mpc.get_tvp_template()
    target = {"r": np.zeros(2)}
    mpc.set_tvp_fun(lambda t: _fill(template, target))
    mpc.setup()
    mpc.x0 = np.concatenate([x0, u0])
    mpc.u0 = u0
    mpc.set_initial_guess()
    return mpc, target


def _fill(template, target):  # type: ignore[no-untyped-def]
    for k in range(len(template["_tvp"])):
        template["_tvp", k, "r"] = target["r"]
    return template


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=250)
    args = parser.parse_args()
    spec = scenario_spec(load_scenario())
    plant = SURGE_TANK
    x0 = np.array(spec.linear.x0)
    u0 = np.array(spec.linear.u0)
    d = list(spec.linear.d0)
    R = setpoints(args.samples, x0)
    Q = np.array(TUNING.settings(spec).Q)
    arms = {"reference nmpc, 30 moves": reference(False),
            "reference nmpc as shipped": reference(True)}
    for c in arms.values():
        c.init(spec)
    with warnings.catch_warnings():  # CasADi's numpy-mode notice, once, from do-mpc's calls
        warnings.simplefilter("ignore")
        dmpc, target = do_mpc_controller(spec, x0, u0)
    labels = [*arms, "do-mpc, 30 moves"]
    x = {label: x0.tolist() for label in labels}
    u = {label: u0.tolist() for label in labels}
    times: dict[str, list[float]] = {label: [] for label in labels}
    sse = dict.fromkeys(labels, 0.0)
    iterations = []
    for k in range(args.samples):
        for label in labels:  # interleaved: each tick of each, in turn
            y = np.array(x[label])
            obs = Observation(k=k, t=k * spec.dt, y=tuple(y), r=tuple(R[k]),
                              u_prev=tuple(u[label]))
            t0 = time.perf_counter()
            if label in arms:
                move = list(arms[label].step(obs))
            else:
                target["r"] = R[k]
                move = np.asarray(dmpc.make_step(np.concatenate([y, u[label]]))).ravel()
                move = move.tolist()
            times[label].append(time.perf_counter() - t0)
            if label not in arms:
                iterations.append(int(dmpc.solver_stats["iter_count"]))
            sse[label] += float(np.sum(Q * (y - R[k]) ** 2))
            u[label] = move
            x[label] = rk4_step(plant, x[label], move, d, plant.dt)
    base = np.median(times["do-mpc, 30 moves"])
    print(f"{args.samples} samples, set-point steps every 0.2 h; tick in ms")
    print(f"{'controller':28s} {'median':>8s} {'p99':>8s} {'do-mpc / it':>12s} {'Q-SSE':>10s}")
    for label in labels:
        t = np.array(times[label]) * 1e3
        print(f"{label:28s} {np.median(t):8.3f} {np.percentile(t, 99):8.3f} "
              f"{base / np.median(times[label]):12.1f} {sse[label]:10.5f}")
    print(f"IPOPT iterations a step: median {np.median(iterations):.0f}, "
          f"max {max(iterations)}")


if __name__ == "__main__":
    main()

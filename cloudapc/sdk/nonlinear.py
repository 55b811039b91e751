"""CasADi helpers for vendors that use the plant's nonlinear model."""

from __future__ import annotations

import casadi as ca
import numpy as np
import numpy.typing as npt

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


class Compiled:
    """A CasADi function called through its buffer interface, on arrays allocated once.

    Calling a ``ca.Function`` with numpy arguments builds a ``DM`` per argument and converts
    every result back (tens of microseconds each, a dense Jacobian far more); here the inputs
    are copied into preallocated arrays and the function writes its (dense) outputs into
    preallocated arrays in place. The outputs returned are those arrays: copy one to keep it
    past the next call.
    """

    def __init__(self, f: ca.Function) -> None:
        if not all(f.sparsity_in(i).is_dense() for i in range(f.n_in())):
            raise ValueError(f"{f.name()}: every input must be dense to be called by buffer")
        if not all(f.sparsity_out(i).is_dense() for i in range(f.n_out())):
            ins = f.sx_in() if f.is_a("SXFunction") else f.mx_in()
            f = ca.Function(f.name(), ins, [ca.densify(o) for o in f.call(ins)])  # type: ignore[arg-type, misc]
        self.function = f
        self._args = [np.zeros(f.nnz_in(i)) for i in range(f.n_in())]
        # column-major, as CasADi stores a matrix
        self.outputs = [np.zeros(r if c == 1 else (r, c), order="F")
                        for r, c in (f.size_out(i) for i in range(f.n_out()))]
        self._buffer, self._eval = f.buffer()
        for i, a in enumerate(self._args):
            self._buffer.set_arg(i, memoryview(a))  # type: ignore[arg-type, call-arg]
        for i, o in enumerate(self.outputs):
            flat = o.reshape(-1, order="F")  # a view: the function writes into ``o``
            self._buffer.set_res(i, memoryview(flat))  # type: ignore[arg-type, call-arg]

    def __deepcopy__(self, memo: dict[int, object]) -> Compiled:
        """A copy with buffers of its own (the function itself is immutable, and shared)."""
        return Compiled(self.function)

    def __call__(self, *args: npt.ArrayLike) -> list[np.ndarray]:
        for i, (buf, a) in enumerate(zip(self._args, args, strict=True)):
            if np.size(a) != buf.size:  # never spread a shorter argument across the input
                raise ValueError(f"{self.function.name()}: input {i} takes {buf.size} values, "
                                 f"got {np.size(a)}")
            buf[...] = np.reshape(a, -1)
        self._eval()
        return self.outputs

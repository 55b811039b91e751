"""Linear-systems numerics of the controllability analysis, on plain matrices.

Everything here works on a continuous-time model ``dx = A x + B u + G_d d``, ``y = C x + D u``
(``A (n_x, n_x)``, ``B (n_x, n_u)``, ``C (n_y, n_x)``, ``D (n_y, n_u)``); frequencies are in rad
per the model's time unit. Following Skogestad and Postlethwaite (2005), as the seed's appendix
"Surge Tank Model Input/Output Controllability Analysis" does.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

#: a residue whose magnitude is below this share of the largest one is taken as an exact zero
_RESIDUE_RTOL = 1e-9
#: eigenvector matrices worse conditioned than this are taken as defective (no residue form)
_MAX_MODAL_COND = 1e8


def controllability_matrix(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """``[B, AB, ..., A^(n-1) B]``, shape ``(n_x, n_x n_u)`` (eq. cntrblty)."""
    blocks = [B]
    for _ in range(A.shape[0] - 1):
        blocks.append(A @ blocks[-1])
    return np.hstack(blocks)


def observability_matrix(A: np.ndarray, C: np.ndarray) -> np.ndarray:
    """``[C; CA; ...; C A^(n-1)]``, shape ``(n_y n_x, n_x)`` (eq. obsrvblty)."""
    blocks = [C]
    for _ in range(A.shape[0] - 1):
        blocks.append(blocks[-1] @ A)
    return np.vstack(blocks)


def modes(A: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Poles (eigenvalues of ``A``, slowest first) and right eigenvectors as columns.

    Each eigenvector has unit length and its largest entry real and positive, so that the
    surge tank's come out as ``e1, e2`` exactly as the seed prints them.
    """
    lam, V = np.linalg.eig(A)
    order = np.lexsort((np.abs(lam.imag), -lam.real))
    lam, V = lam[order], V[:, order]
    for k in range(V.shape[1]):
        i = int(np.argmax(np.abs(V[:, k])))
        V[:, k] *= np.conj(V[i, k]) / abs(V[i, k])
    return _clean(lam), _clean(V)


def invariant_zeros(A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray) -> np.ndarray:
    """Finite invariant zeros: where the Rosenbrock system matrix ``[[sI-A, -B], [C, D]]`` loses
    rank, computed as the finite generalized eigenvalues of ``([[A, B], [-C, -D]], diag(I, 0))``.

    A non-square plant is first squared down by fixed random projections; each candidate zero
    is then kept only if the original system matrix really loses rank there.
    """
    n_x, n_u = B.shape
    n_y = C.shape[0]
    Bs, Cs, Ds = B, C, D
    if n_y != n_u:
        m = min(n_y, n_u)
        rng = np.random.default_rng(20050101)
        L = np.linalg.qr(rng.standard_normal((n_y, n_y)))[0][:m, :]
        R = np.linalg.qr(rng.standard_normal((n_u, n_u)))[0][:, :m]
        Bs, Cs, Ds = B @ R, L @ C, L @ D @ R
    m = Bs.shape[1]
    M = np.block([[A, Bs], [-Cs, -Ds]])
    N = np.block([[np.eye(n_x), np.zeros((n_x, m))],
                  [np.zeros((m, n_x)), np.zeros((m, m))]])
    w = scipy.linalg.eig(M, N, right=False, homogeneous_eigvals=True)
    alpha, beta = np.asarray(w[0]), np.asarray(w[1])
    scale = max(1.0, float(np.linalg.norm(M, 2)))
    finite = np.abs(beta) * 1e8 * scale > np.abs(alpha)
    candidates = alpha[finite] / beta[finite]
    if n_y != n_u:
        candidates = np.array([z for z in candidates if _drops_rank(A, B, C, D, z)])
    candidates = np.asarray(candidates, dtype=complex)
    return _clean(candidates[np.lexsort((candidates.imag, -candidates.real))])


def _system_matrix(A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray,
                   s: complex) -> np.ndarray:
    return np.block([[s * np.eye(A.shape[0]) - A, -B], [C, D]])


def _drops_rank(A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray, z: complex) -> bool:
    """True when the system matrix has lower rank at ``z`` than at a generic point."""
    rng = np.random.default_rng(1)
    generic = complex(*rng.standard_normal(2)) * (1.0 + abs(z))
    normal = np.linalg.matrix_rank(_system_matrix(A, B, C, D, generic), tol=1e-8)
    return bool(np.linalg.matrix_rank(_system_matrix(A, B, C, D, z), tol=1e-8) < normal)


def frequency_response(A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray,
                       omega: np.ndarray) -> np.ndarray:
    """``G(j w) = C (j w I - A)^-1 B + D`` for each ``w`` in ``omega``: shape ``(n_w, n_y, n_u)``.

    ``omega`` must avoid the poles on the imaginary axis (``w = 0`` for an integrating plant).
    """
    n_x = A.shape[0]
    out = np.empty((len(omega), C.shape[0], B.shape[1]), dtype=complex)
    for k, w in enumerate(omega):
        out[k] = C @ np.linalg.solve(1j * w * np.eye(n_x) - A, B) + D
    return out


def rga(G: np.ndarray) -> np.ndarray:
    """Relative gain array ``G x (G^-1)^T`` (eq. RGA), element by element; pseudo-inverse for a
    non-square ``G``. Works on one matrix ``(n_y, n_u)`` or a stack ``(n_w, n_y, n_u)``."""
    return G * np.swapaxes(np.linalg.pinv(G), -1, -2)


@dataclass(frozen=True, slots=True)
class Residue:
    """One term ``R / (s - pole)`` of a transfer-function matrix, ``R`` of shape ``(n_y, n_u)``."""

    pole: complex
    R: np.ndarray


def residues(A: np.ndarray, B: np.ndarray, C: np.ndarray) -> list[Residue] | None:
    """Partial fractions ``C (sI - A)^-1 B = sum_k R_k / (s - p_k)`` from the modal decomposition.

    Repeated poles are merged; terms whose residue is zero everywhere are dropped. ``None`` when
    ``A`` is not diagonalisable (a Jordan block has no such form).
    """
    lam, V = np.linalg.eig(A)
    if A.shape[0] and np.linalg.cond(V) > _MAX_MODAL_COND:
        return None
    W = np.linalg.inv(V)
    groups: list[tuple[complex, np.ndarray]] = []
    for k, p in enumerate(lam):
        R = np.outer(C @ V[:, k], W[k, :] @ B)
        for i, (q, S) in enumerate(groups):
            if abs(p - q) <= 1e-9 * max(1.0, abs(p)):
                groups[i] = (q, S + R)
                break
        else:
            groups.append((complex(p), R))
    scale = max((float(np.max(np.abs(R))) for _, R in groups if R.size), default=0.0)
    out = []
    for p, R in groups:
        R = np.where(np.abs(R) <= _RESIDUE_RTOL * scale, 0.0, R)
        if np.any(R != 0):
            out.append(Residue(pole=complex(_clean(np.array([p]))[0]), R=_clean(R)))
    out.sort(key=lambda r: (-r.pole.real, abs(r.pole.imag)))
    return out


def transfer_strings(terms: list[Residue], D: np.ndarray) -> list[list[str]]:
    """Each element of ``sum_k R_k / (s - p_k) + D`` written out, e.g. ``85.71/s``,
    ``-60/(s+75)``; a complex pair is written as one second-order term."""
    n_y, n_u = D.shape
    out = [["" for _ in range(n_u)] for _ in range(n_y)]
    for i in range(n_y):
        for j in range(n_u):
            parts = []
            for t in terms:
                r, p = complex(t.R[i, j]), t.pole
                if r == 0 or p.imag < 0:
                    continue  # the lower member of a complex pair is folded into the upper
                if p.imag == 0:
                    parts.append(f"{_num(r.real)}/{_first_order(p.real)}")
                else:  # r/(s-p) + conj: (2 Re r s - 2 Re(r conj p)) / (s^2 - 2 Re p s + |p|^2)
                    b1, b0 = 2 * r.real, -2 * (r * p.conjugate()).real
                    a1, a0 = -2 * p.real, abs(p) ** 2
                    big = max(abs(b1), abs(b0))
                    num = (_num(b0) if abs(b1) <= _RESIDUE_RTOL * big else
                           f"{_num(b1)}*s" if abs(b0) <= _RESIDUE_RTOL * big else
                           f"({_num(b1)}*s {_signed(b0)})")
                    den = (f"(s^2 + {_num(a0)})" if a1 == 0 else
                           f"(s^2 {_signed(a1)}*s {_signed(a0)})")
                    parts.append(f"{num}/{den}")
            if D[i, j] != 0:
                parts.append(_num(float(D[i, j])))
            out[i][j] = " + ".join(parts).replace("+ -", "- ") if parts else "0"
    return out


def _first_order(p: float) -> str:
    return "s" if p == 0 else f"(s{_signed(-p, space=False)})"


def _num(v: float) -> str:
    return f"{v:.4g}"


def _signed(v: float, space: bool = True) -> str:
    sign = "+" if v >= 0 else "-"
    return f"{sign}{' ' if space else ''}{abs(v):.4g}"


def _clean(a: np.ndarray) -> np.ndarray:
    """Round-off below 1e-12 (relative to the largest entry) set to exact zeros, ``-0`` to 0."""
    a = np.array(a, dtype=complex)
    tol = 1e-12 * max(1.0, float(np.max(np.abs(a)))) if a.size else 0.0
    re = np.where(np.abs(a.real) <= tol, 0.0, a.real)
    im = np.where(np.abs(a.imag) <= tol, 0.0, a.imag)
    return re + 1j * im

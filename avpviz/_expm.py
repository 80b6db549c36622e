"""Vectorised matrix exponential for stacks of small matrices (private).

The zero-order-hold discretisation of :mod:`avpviz.vehicle` needs ``expm`` of
one augmented matrix per sample (tens of thousands of 3 x 3 matrices), where a
loop over :func:`scipy.linalg.expm` costs seconds. :func:`zoh` does the whole
stack at once: a closed-form fast path for the 2-state bicycle model and a
batched Pade [13/13] scaling-and-squaring (Higham 2005) for any size.
Kept apart from ``vehicle.py`` so the model module reads as physics, not numerics.
"""

from __future__ import annotations

import numpy as np

# Pade [13/13] coefficients and the scaling threshold of Higham (2005),
# "The scaling and squaring method for the matrix exponential revisited".
_PADE13 = (
    64764752532480000.0,
    32382376266240000.0,
    7771770303897600.0,
    1187353796428800.0,
    129060195264000.0,
    10559470521600.0,
    670442572800.0,
    33522128640.0,
    1323241920.0,
    40840800.0,
    960960.0,
    16380.0,
    182.0,
    1.0,
)
_THETA13 = 5.371920351148152


def _expm_stack(M: np.ndarray) -> np.ndarray:
    """Matrix exponential of a stack of small matrices, shape (N, n, n).

    scipy.linalg.expm loops over a stack in Python (about 2 s for 90,000 3x3
    matrices here); this is the same scaling-and-squaring Pade-13 method
    vectorised over the stack. Each matrix gets its own scaling, so each result
    depends on its own matrix only.
    """
    N, n, _ = M.shape
    if N == 0:
        return M.copy()
    norm = np.abs(M).sum(axis=-2).max(axis=-1)  # 1-norm
    with np.errstate(divide="ignore"):
        s = np.where(norm > _THETA13, np.ceil(np.log2(norm / _THETA13)), 0.0)
    s = s.astype(np.int64)
    X = M * np.ldexp(1.0, -s)[:, None, None]
    b = _PADE13
    eye = np.eye(n)
    X2 = X @ X
    X4 = X2 @ X2
    X6 = X4 @ X2
    U = X @ (
        X6 @ (b[13] * X6 + b[11] * X4 + b[9] * X2) + b[7] * X6 + b[5] * X4 + b[3] * X2 + b[1] * eye
    )
    V = X6 @ (b[12] * X6 + b[10] * X4 + b[8] * X2) + b[6] * X6 + b[4] * X4 + b[2] * X2 + b[0] * eye
    R = np.linalg.solve(V - U, V + U)
    for i in range(int(s.max())):
        sel = s > i
        R[sel] = R[sel] @ R[sel]
    return R


def _bmul(X: np.ndarray, Y: np.ndarray) -> np.ndarray:
    """Product of stacks of block matrices ``[[P, p], [0, s]]`` (P 2x2).

    Stored component-major, shape (7, N): P = (a, b, c, d) row by row,
    p = (e, f), s. Elementwise arithmetic over N is far faster than numpy's
    matmul over a stack of tiny matrices.
    """
    a1, b1, c1, d1, e1, f1, s1 = X
    a2, b2, c2, d2, e2, f2, s2 = Y
    return np.stack(
        [
            a1 * a2 + b1 * c2,
            a1 * b2 + b1 * d2,
            c1 * a2 + d1 * c2,
            c1 * b2 + d1 * d2,
            a1 * e2 + b1 * f2 + e1 * s2,
            c1 * e2 + d1 * f2 + f1 * s2,
            s1 * s2,
        ]
    )


_BEYE = np.array([1.0, 0.0, 0.0, 1.0, 0.0, 0.0, 1.0])[:, None]


def _expm_aug2(F: np.ndarray, g: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``expm([[F, g], [0, 0]])`` for stacks F (N, 2, 2), g (N, 2).

    The Pade-13 scaling-and-squaring method of :func:`_expm_stack`, written
    for the block-triangular augmented matrix of a 2-state, 1-input system.
    Returns the blocks ``(exp(F), phi1(F) g)``.
    """
    N = F.shape[0]
    M = np.stack([F[:, 0, 0], F[:, 0, 1], F[:, 1, 0], F[:, 1, 1], g[:, 0], g[:, 1], np.zeros(N)])
    norm = np.maximum.reduce(
        [np.abs(M[0]) + np.abs(M[2]), np.abs(M[1]) + np.abs(M[3]), np.abs(M[4]) + np.abs(M[5])]
    )
    with np.errstate(divide="ignore"):
        s = np.where(norm > _THETA13, np.ceil(np.log2(norm / _THETA13)), 0.0)
    s = s.astype(np.int64)
    X = M * np.ldexp(1.0, -s)
    b = _PADE13
    X2 = _bmul(X, X)
    X4 = _bmul(X2, X2)
    X6 = _bmul(X4, X2)
    U = _bmul(
        X,
        _bmul(X6, b[13] * X6 + b[11] * X4 + b[9] * X2)
        + b[7] * X6
        + b[5] * X4
        + b[3] * X2
        + b[1] * _BEYE,
    )
    V = (
        _bmul(X6, b[12] * X6 + b[10] * X4 + b[8] * X2)
        + b[6] * X6
        + b[4] * X4
        + b[2] * X2
        + b[0] * _BEYE
    )
    # Inverse of the block-triangular denominator W = V - U.
    wa, wb, wc, wd, we, wf, ws = V - U
    det = wa * wd - wb * wc
    ia, ib, ic, id_ = wd / det, -wb / det, -wc / det, wa / det
    inv = np.stack(
        [ia, ib, ic, id_, -(ia * we + ib * wf) / ws, -(ic * we + id_ * wf) / ws, 1.0 / ws]
    )
    R = _bmul(inv, V + U)
    for i in range(int(s.max(initial=0))):
        sel = s > i
        R[:, sel] = _bmul(R[:, sel], R[:, sel])
    Ad = np.stack([R[0], R[1], R[2], R[3]], axis=-1).reshape(N, 2, 2)
    Bd = np.stack([R[4], R[5]], axis=-1)
    return Ad, Bd


def zoh(A: np.ndarray, B: np.ndarray, dt: np.ndarray):
    """ZOH of stacks A (N, n, n), B (N, n), dt (N,)."""
    N, n, _ = A.shape
    if n == 2:  # the bicycle model: fast path
        return _expm_aug2(A * dt[:, None, None], B * dt[:, None])
    M = np.zeros((N, n + 1, n + 1))
    M[:, :n, :n] = A * dt[:, None, None]
    M[:, :n, n] = B * dt[:, None]
    E = _expm_stack(M)
    return E[:, :n, :n], E[:, :n, n]

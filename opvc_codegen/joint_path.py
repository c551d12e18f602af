"""Joint path q_r = f(s), s in [0, 1], with f' and f'' (Sec. II).

Stored as values of f, f', f'' on increasing nodes and evaluated between them with the quintic
Hermite interpolant, which is C2 and reproduces f, f', f'' at the nodes. So q_r, q̇_r = f' ṡ and
q̈_r = f' s̈ + f'' ṡ² are derivatives of one C2 curve, consistent to rounding at any s, which the
computed-torque controller (18) with its stiff gains relies on.
"""

from __future__ import annotations

import bisect
from dataclasses import dataclass

import numpy as np

from .errors import InputShapeError


def _hermite5(t: np.ndarray, h: np.ndarray):
    """Quintic Hermite basis at local t in [0, 1] for interval width h: value, d/ds, d2/ds2."""
    t2, t3, t4, t5 = t * t, t**3, t**4, t**5
    H = np.stack([
        1 - 10 * t3 + 15 * t4 - 6 * t5,
        t - 6 * t3 + 8 * t4 - 3 * t5,
        0.5 * t2 - 1.5 * t3 + 1.5 * t4 - 0.5 * t5,
        10 * t3 - 15 * t4 + 6 * t5,
        -4 * t3 + 7 * t4 - 3 * t5,
        0.5 * t3 - t4 + 0.5 * t5,
    ])
    dH = np.stack([
        -30 * t2 + 60 * t3 - 30 * t4,
        1 - 18 * t2 + 32 * t3 - 15 * t4,
        t - 4.5 * t2 + 6 * t3 - 2.5 * t4,
        30 * t2 - 60 * t3 + 30 * t4,
        -12 * t2 + 28 * t3 - 15 * t4,
        1.5 * t2 - 4 * t3 + 2.5 * t4,
    ])
    ddH = np.stack([
        -60 * t + 180 * t2 - 120 * t3,
        -36 * t + 96 * t2 - 60 * t3,
        1 - 9 * t + 18 * t2 - 10 * t3,
        60 * t - 180 * t2 + 120 * t3,
        -24 * t + 84 * t2 - 60 * t3,
        3 * t - 12 * t2 + 10 * t3,
    ])
    # Basis multiplies (p0, h m0, h^2 c0, p1, h m1, h^2 c1); convert derivatives to d/ds.
    return H, dH / h, ddH / h**2


# Monomial coefficients (powers 0..5) of the same quintic Hermite basis (order p0, h m0, h^2 c0,
# p1, h m1, h^2 c1): the scalar path evaluates t-powers against per-interval coefficient tables.
_HERMITE_MONO = np.array([
    [1, 0, 0, -10, 15, -6],
    [0, 1, 0, -6, 8, -3],
    [0, 0, 0.5, -1.5, 1.5, -0.5],
    [0, 0, 0, 10, -15, 6],
    [0, 0, 0, -4, 7, -3],
    [0, 0, 0, 0.5, -1, 0.5],
], dtype=float)


@dataclass(frozen=True)
class JointPath:
    """f, f', f'' sampled on ``s`` (shape (M,)), arrays of shape (M, n)."""

    s: np.ndarray
    q: np.ndarray
    dq: np.ndarray
    ddq: np.ndarray

    def __post_init__(self) -> None:
        s = np.asarray(self.s, float)
        if s.ndim != 1 or s.size < 2 or not np.all(np.diff(s) > 0):
            raise InputShapeError("JointPath.s must be a strictly increasing 1-D array of >= 2 nodes")
        for name in ("q", "dq", "ddq"):
            arr = np.asarray(getattr(self, name), float)
            if arr.ndim != 2 or arr.shape[0] != s.size:
                raise InputShapeError(
                    f"JointPath.{name} must have shape ({s.size}, n_joints), got {arr.shape}"
                )
            if not np.all(np.isfinite(arr)):
                raise InputShapeError(f"JointPath.{name} has non-finite entries")
        # scalar fast path (the 1 kHz loop): per-interval monomial coefficients (M-1, 6, n)
        q, dq, ddq = (np.asarray(getattr(self, k), float) for k in ("q", "dq", "ddq"))
        h = np.diff(s)[:, None]
        coef = np.stack([q[:-1], h * dq[:-1], h**2 * ddq[:-1], q[1:], h * dq[1:], h**2 * ddq[1:]],
                        axis=1)
        fast = {"_C": np.einsum("bp,ibn->ipn", _HERMITE_MONO, coef), "_s_list": s.tolist(),
                "_h_list": np.diff(s).tolist(), "_s0": float(s[0]), "_s1": float(s[-1]),
                "_m": s.size - 1, "_tp": np.zeros(6), "_dtp": np.zeros(6), "_ddtp": np.zeros(6)}
        for k, v in fast.items():
            object.__setattr__(self, k, v)

    @property
    def n_joints(self) -> int:
        return self.q.shape[1]

    @property
    def monomial_coefficients(self) -> np.ndarray:
        """(M-1, 6, n): on interval i, f(s) = Σ_p C[i, p] t^p with t = (s - s_i) / (s_i+1 - s_i),
        the quintic Hermite interpolant of (q, f', f'') at its two nodes (scalar :meth:`eval` uses it)."""
        return self._C

    def eval(self, s) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """f(s), f'(s), f''(s) for scalar s (shape (n,)) or an array (shape (len, n)); s is clamped.

        A Python/NumPy scalar takes the fast path (bisection, monomial tables, no temporary arrays
        beyond the three results); it agrees with the array path to rounding."""
        if type(s) is float:  # the 1 kHz loop's s: no np.ndim dispatch
            return self._eval_scalar(s)
        scalar = np.ndim(s) == 0
        if scalar:
            return self._eval_scalar(float(s))
        ss = np.clip(np.atleast_1d(np.asarray(s, float)), self.s[0], self.s[-1])
        i = np.clip(np.searchsorted(self.s, ss, side="right") - 1, 0, self.s.size - 2)
        h = self.s[i + 1] - self.s[i]
        H, dH, ddH = _hermite5((ss - self.s[i]) / h, h)
        hh = h[:, None]
        coef = (self.q[i], hh * self.dq[i], hh**2 * self.ddq[i],
                self.q[i + 1], hh * self.dq[i + 1], hh**2 * self.ddq[i + 1])
        out = []
        for B in (H, dH, ddH):
            out.append(sum(B[k][:, None] * coef[k] for k in range(6)))
        if scalar:
            return out[0][0], out[1][0], out[2][0]
        return out[0], out[1], out[2]

    def _eval_scalar(self, s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        s = min(max(s, self._s0), self._s1)
        i = bisect.bisect_right(self._s_list, s) - 1
        if i >= self._m:
            i = self._m - 1
        elif i < 0:
            i = 0
        h = self._h_list[i]
        t = (s - self._s_list[i]) / h
        t2 = t * t
        t3 = t2 * t
        t4 = t3 * t
        tp, dtp, ddtp = self._tp, self._dtp, self._ddtp
        tp[0] = 1.0; tp[1] = t; tp[2] = t2; tp[3] = t3; tp[4] = t4; tp[5] = t4 * t  # noqa: E702
        ih = 1.0 / h
        ih2 = ih * ih
        dtp[1] = ih; dtp[2] = 2 * t * ih; dtp[3] = 3 * t2 * ih; dtp[4] = 4 * t3 * ih  # noqa: E702
        dtp[5] = 5 * t4 * ih
        ddtp[2] = 2 * ih2; ddtp[3] = 6 * t * ih2; ddtp[4] = 12 * t2 * ih2  # noqa: E702
        ddtp[5] = 20 * t3 * ih2
        C = self._C[i]
        return tp @ C, dtp @ C, ddtp @ C

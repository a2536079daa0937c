"""The configuration of the linear(ised) MPC with discrete-time CBF constraints
(:mod:`cbfkit_mj.planners.mpc`): horizon, step, weights, limits, decay rates, solver; checked
when built, errors naming the field and the value."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from cbfkit_mj import _validate

INTEGRATORS = ("rk4", "euler")
SOLVERS = ("qpax", "osqp")


def _matrix(name: str, value: Any, size: int | None, definite: bool) -> np.ndarray:
    """``(d, d)`` symmetric matrix from a matrix or its diagonal ``(d,)``; PSD (PD if
    ``definite``)."""
    a = _validate.as_array(name, value)
    if a.ndim == 1:
        a = np.diag(a)
    if a.ndim != 2 or a.shape[0] != a.shape[1] or a.shape[0] < 1:
        raise ValueError(f"{name} must be a (d, d) matrix or a (d,) diagonal, got shape {a.shape}")
    if size is not None and a.shape[0] != size:
        raise ValueError(f"{name} must be ({size}, {size}), got shape {a.shape}")
    if not np.allclose(a, a.T, rtol=1e-9, atol=1e-12):
        raise ValueError(f"{name} must be symmetric, got {a.tolist()}")
    eig = np.linalg.eigvalsh(a)
    low = 1e-12 * max(1.0, abs(eig[-1]))
    if (definite and eig[0] <= low) or eig[0] < -low:
        kind = "positive definite" if definite else "positive semidefinite"
        raise ValueError(f"{name} must be {kind}, got eigenvalues {eig.tolist()}")
    return a


def _vector(name: str, value: Any, size: int, default: float, finite: bool = True) -> np.ndarray:
    if value is None:
        return np.full(size, default)
    v = _validate.as_array(name, value, finite=finite)
    v = np.broadcast_to(v, (size,)) if v.ndim == 0 else v
    if v.shape != (size,) or np.any(np.isnan(v)):
        raise ValueError(f"{name} must be a number or ({size},) without NaN, got {v.tolist()}")
    return np.array(v, float)


def _freeze(a: np.ndarray) -> tuple:
    return tuple(map(_freeze, a)) if a.ndim > 1 else tuple(float(v) for v in a)


@dataclass(frozen=True)
class MPCConfig:
    """Configuration of the MPC (data; checked and normalised to tuples on creation).

    horizon: ``N >= 1`` steps. dt: step [s] > 0. Q: ``(n, n)`` or its diagonal ``(n,)``, PSD,
    stage state weight. R: ``(m, m)`` or ``(m,)``, PD, input weight. QN: terminal weight (PSD,
    default ``Q``). u_min, u_max: ``(m,)`` or a number, input box (``-inf``/``inf`` allowed,
    default none). gamma: discrete CBF rate in ``(0, 1]`` (``h_{k+1} >= (1 - gamma) h_k``), or
    a sequence of rates, one per barrier (in the barriers' order).
    x_ref: ``(n,)`` target state (default 0). u_ref: ``(m,)`` reference input (default 0),
    also the inputs held for the first linearisation. iterations: linearisations per call
    (>= 1; more than 1 is a sequential QP for nonlinear models). integrator: ``"rk4"`` or
    ``"euler"`` (discretisation of ``dynamics``). solver: QP backend, ``"qpax"`` or ``"osqp"``.
    max_iter: qpax's interior-point iterations (``None``: the backend's default, 100; in
    float32 every solve runs all of them). slack_weight: ``rho > 0`` of the soft rows of the
    module docstring (``None``: hard rows; qpax only).
    """

    horizon: int = 20
    dt: float = 0.1
    Q: Any = (1.0,)
    R: Any = (0.1,)
    QN: Any = None
    u_min: Any = None
    u_max: Any = None
    gamma: Any = 0.3
    x_ref: Any = None
    u_ref: Any = None
    iterations: int = 1
    integrator: str = "rk4"
    solver: str = "qpax"
    max_iter: int | None = None
    slack_weight: float | None = None

    def __post_init__(self) -> None:
        s = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731
        s("horizon", _validate.positive_int("horizon", self.horizon))
        s("dt", _validate.positive("dt", self.dt))
        q = _matrix("Q", self.Q, None, False)
        n = q.shape[0]
        r = _matrix("R", self.R, None, True)
        m = r.shape[0]
        qn = q if self.QN is None else _matrix("QN", self.QN, n, False)
        lo = _vector("u_min", self.u_min, m, -np.inf, finite=False)
        hi = _vector("u_max", self.u_max, m, np.inf, finite=False)
        if np.any(lo > hi) or np.any(lo == np.inf) or np.any(hi == -np.inf):
            raise ValueError(
                f"u_min must be <= u_max (finite or -inf/+inf), got u_min={lo.tolist()}, "
                f"u_max={hi.tolist()}"
            )
        many = isinstance(self.gamma, tuple | list | np.ndarray)
        gs = [_validate.finite("gamma", v) for v in (self.gamma if many else [self.gamma])]
        if not gs or not all(0.0 < v <= 1.0 for v in gs):
            raise ValueError(
                f"gamma must be in (0, 1] (or one such per barrier), got {self.gamma!r}"
            )
        g = tuple(gs) if many else gs[0]
        xr = _vector("x_ref", self.x_ref, n, 0.0)
        ur = _vector("u_ref", self.u_ref, m, 0.0)
        s("iterations", _validate.positive_int("iterations", self.iterations))
        _validate.one_of("integrator", self.integrator, INTEGRATORS)
        _validate.one_of("solver", self.solver, SOLVERS)
        if self.max_iter is not None:
            s("max_iter", _validate.positive_int("max_iter", self.max_iter))
        if self.slack_weight is not None:
            s("slack_weight", _validate.positive("slack_weight", self.slack_weight))
        if self.solver != "qpax" and (self.max_iter is not None or self.slack_weight is not None):
            raise ValueError(
                f"max_iter and slack_weight need solver 'qpax', got solver={self.solver!r}"
            )
        for k, v in (("Q", q), ("R", r), ("QN", qn), ("u_min", lo), ("u_max", hi)):
            s(k, _freeze(v))
        s("gamma", g)
        s("x_ref", _freeze(xr))
        s("u_ref", _freeze(ur))

    @property
    def n(self) -> int:
        """State size (from ``Q``)."""
        return len(self.Q)

    @property
    def m(self) -> int:
        """Input size (from ``R``)."""
        return len(self.R)


__all__ = ["INTEGRATORS", "MPCConfig", "SOLVERS"]

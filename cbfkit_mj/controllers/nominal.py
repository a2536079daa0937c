"""Nominal (reference) controllers ``controller(t, x) -> (u, data)`` for the CBF-QPs.

- :func:`proportional_unicycle`: proportional goal seeking for the dynamic unicycle
  ``x = [px, py, v, theta]``, ``u = [a, omega]`` (the paper's Listing 1 law) and the kinematic one
  ``x = [px, py, theta]``, ``u = [v, omega]``.
- :func:`lqr_gain`, :func:`lqr`: continuous-time LQR, the Riccati equation
  ``A'S + SA - S B R^{-1} B'S + Q = 0`` solved once at setup by
  ``scipy.linalg.solve_continuous_are``; ``u = u_ref - K (x - x_ref)``, ``K = R^{-1} B'S``.
- :func:`linearize`, :func:`lqr_linearized`: LQR on the Jacobian linearisation of
  ``f(x) + g(x) u`` at an equilibrium (autodiff at setup).
- :func:`lqr_unicycle`: LQR on the feedback-linearised dynamic unicycle (the HSR's nominal law).

All gains are computed in float64 NumPy at setup; the returned controllers are pure JAX.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from cbfkit_mj import _validate

Array = jax.Array


def _wrap(a: Array) -> Array:
    return jnp.arctan2(jnp.sin(a), jnp.cos(a))


def proportional_unicycle(
    goal: Sequence[float] | Array,
    kp: float = 1.0,
    k_omega: float | None = None,
    model: str = "dynamic",
    v_max: float | None = None,
) -> Callable[[Array, Array], tuple[Array, dict[str, Array]]]:
    """Proportional goal seeking for a unicycle; ``goal: (2,)`` [m].

    With ``d = |p - goal|`` [m] and the heading error ``e = wrap(atan2(goal - p) - theta)`` [rad]:

    - ``model="dynamic"`` (``x = [px, py, v, theta]``): ``a = kp (d* - v)``, ``omega = k_omega e``
      with the target speed ``d* = d`` (the paper's law), or ``min(d, v_max)`` if ``v_max``;
    - ``model="kinematic"`` (``x = [px, py, theta]``): ``v = kp d cos(e)`` (clipped to
      ``|v| <= v_max``), ``omega = k_omega e``.

    ``k_omega`` defaults to ``kp``. ``data = {"distance": d}``.
    """
    gl = _validate.as_array("goal", goal, shape=(2,))
    k = _validate.positive("kp", kp)
    kw = k if k_omega is None else _validate.positive("k_omega", k_omega)
    model = _validate.one_of("model", model, ("dynamic", "kinematic"))
    vm = None if v_max is None else _validate.positive("v_max", v_max)
    xg, yg = float(gl[0]), float(gl[1])
    ith = 3 if model == "dynamic" else 2

    def controller(t: Array, x: Array) -> tuple[Array, dict[str, Array]]:
        ex, ey = xg - x[0], yg - x[1]
        d = jnp.sqrt(ex * ex + ey * ey)
        e = _wrap(jnp.arctan2(ey, ex) - x[ith])
        if model == "dynamic":
            target = d if vm is None else jnp.minimum(d, vm)
            u = jnp.stack([k * (target - x[2]), kw * e])
        else:
            v = k * d * jnp.cos(e)
            if vm is not None:
                v = jnp.clip(v, -vm, vm)
            u = jnp.stack([v, kw * e])
        return u, {"distance": d}

    return controller


def lqr_gain(A: Any, B: Any, Q: Any, R: Any) -> tuple[np.ndarray, np.ndarray]:
    """Continuous-time LQR gain ``K (m, n)`` and Riccati solution ``S (n, n)``.

    ``A (n, n)``, ``B (n, m)``, ``Q (n, n)`` symmetric PSD, ``R (m, m)`` symmetric PD. Minimises
    ``int x'Qx + u'Ru dt`` for ``xdot = A x + B u``. Raises ``ValueError`` if the Riccati equation
    has no stabilising solution (``(A, B)`` not stabilisable or ``(A, Q)`` not detectable).
    """
    a = _validate.as_array("A", A, shape=(None, None))
    n = a.shape[0]
    if a.shape != (n, n):
        raise ValueError(f"A must be square, got shape {a.shape}")
    b = _validate.as_array("B", B, shape=(n, None))
    m = b.shape[1]
    q = _validate.as_array("Q", Q, shape=(n, n))
    r = _validate.as_array("R", R, shape=(m, m))
    for name, mat in (("Q", q), ("R", r)):
        if not np.allclose(mat, mat.T, rtol=1e-9, atol=1e-12):
            raise ValueError(f"{name} must be symmetric, got {mat.tolist()}")
    if np.min(np.linalg.eigvalsh(q)) < -1e-12 * max(1.0, np.abs(q).max()):
        raise ValueError(
            f"Q must be positive semi-definite, got eigenvalues {np.linalg.eigvalsh(q).tolist()}"
        )
    if np.min(np.linalg.eigvalsh(r)) <= 0:
        raise ValueError(
            f"R must be positive definite, got eigenvalues {np.linalg.eigvalsh(r).tolist()}"
        )
    try:
        import scipy.linalg  # imported on use: scipy costs a fraction of a second to import

        s = scipy.linalg.solve_continuous_are(a, b, q, r)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise ValueError(
            f"the Riccati equation has no stabilising solution for these A, B, Q, R: {exc}"
        ) from exc
    k = np.linalg.solve(r, b.T @ s)
    if np.max(np.linalg.eigvals(a - b @ k).real) >= 0:
        raise ValueError(
            "the LQR closed loop A - B K is not stable: (A, B) is not stabilisable "
            "or (A, Q) not detectable"
        )
    return k, s


def lqr(
    A: Any, B: Any, Q: Any, R: Any, x_ref: Any = None, u_ref: Any = None
) -> Callable[[Array, Array], tuple[Array, dict[str, Array]]]:
    """LQR controller ``u = u_ref - K (x - x_ref)`` with ``K`` from :func:`lqr_gain`.

    ``x_ref (n,)`` and ``u_ref (m,)`` default to zero. The returned controller has attributes
    ``gain`` (``K``) and ``riccati`` (``S``; ``V = e'Se`` is a CLF of the linear model).
    ``data = {}``.
    """
    k, s = lqr_gain(A, B, Q, R)
    m, n = k.shape
    xr = np.zeros(n) if x_ref is None else _validate.as_array("x_ref", x_ref, shape=(n,))
    ur = np.zeros(m) if u_ref is None else _validate.as_array("u_ref", u_ref, shape=(m,))
    kj, xrj, urj = jnp.asarray(k), jnp.asarray(xr), jnp.asarray(ur)

    def controller(t: Array, x: Array) -> tuple[Array, dict[str, Array]]:
        dt = x.dtype
        return urj.astype(dt) - kj.astype(dt) @ (x - xrj.astype(dt)), {}

    controller.gain = k  # type: ignore[attr-defined]
    controller.riccati = s  # type: ignore[attr-defined]
    return controller


def linearize(dynamics: Callable, x_eq: Any, u_eq: Any) -> tuple[np.ndarray, np.ndarray]:
    """Jacobian linearisation ``A = d(f + g u)/dx``, ``B = g`` at ``(x_eq (n,), u_eq (m,))``
    (autodiff, float64 NumPy)."""
    if not callable(dynamics):
        raise ValueError(f"dynamics must be callable x -> (f, g), got {dynamics!r}")
    xe = jnp.asarray(_validate.as_array("x_eq", x_eq, shape=(None,)), jnp.float32)
    ue = jnp.asarray(_validate.as_array("u_eq", u_eq, shape=(None,)), jnp.float32)

    def field(x: Array) -> Array:
        f, g = dynamics(x)[:2]
        return f + g @ ue

    a = np.asarray(jax.jacfwd(field)(xe), dtype=float)
    b = np.asarray(dynamics(xe)[1], dtype=float)
    if b.shape != (xe.shape[0], ue.shape[0]):
        raise ValueError(f"g(x_eq) must have shape ({xe.shape[0]}, {ue.shape[0]}), got {b.shape}")
    return a, b


def lqr_linearized(
    dynamics: Callable, x_eq: Any, u_eq: Any, Q: Any, R: Any
) -> Callable[[Array, Array], tuple[Array, dict[str, Array]]]:
    """LQR about the equilibrium ``(x_eq, u_eq)`` of ``f + g u`` (checked: ``|f + g u_eq|``
    small) on its Jacobian linearisation; see :func:`lqr`."""
    a, b = linearize(dynamics, x_eq, u_eq)
    f, g = dynamics(jnp.asarray(x_eq, jnp.float32))[:2]
    res = np.asarray(f + g @ jnp.asarray(u_eq, jnp.float32))
    if np.max(np.abs(res)) > 1e-5 * (1.0 + np.max(np.abs(np.asarray(f)))):
        raise ValueError(f"(x_eq, u_eq) must be an equilibrium, got f + g u_eq = {res.tolist()}")
    return lqr(a, b, Q, R, x_ref=x_eq, u_ref=u_eq)


def lqr_unicycle(
    goal: Sequence[float] | Array,
    Q: Any = None,
    R: Any = None,
    v_min: float = 0.05,
    omega_max: float | None = None,
) -> Callable[[Array, Array], tuple[Array, dict[str, Array]]]:
    """LQR goal seeking for the dynamic unicycle ``x = [px, py, v, theta]``, ``u = [a, omega]``,
    by feedback linearisation of the position.

    With ``e = (cos theta, sin theta)`` and ``e_perp = (-sin theta, cos theta)`` the position obeys
    ``p'' = a e + v omega e_perp``: for ``v != 0`` the map ``(a, omega) -> p''`` is invertible, and
    the virtual input ``mu = p''`` turns the robot into a planar double integrator
    ``z = [p - goal, p']``, ``z' = A z + B mu``, ``A = [[0, I], [0, 0]]``, ``B = [[0], [I]]``. LQR
    gives ``mu = -K z`` (``Q (4, 4)``, ``R (2, 2)``, identity by default), and

        a = e . mu,     omega = (e_perp . mu) / v_s,     v_s = sign(v) max(|v|, v_min)

    (``sign(0) = +1``): the regularisation ``v_min > 0`` [m/s] bounds ``omega`` near standstill,
    where the linearisation is singular; ``|omega| <= omega_max`` [rad/s] if given. ``data``
    holds ``mu (2,)``. Attributes ``gain`` and ``riccati`` as :func:`lqr`.
    """
    gl = _validate.as_array("goal", goal, shape=(2,))
    a_di = np.block([[np.zeros((2, 2)), np.eye(2)], [np.zeros((2, 2)), np.zeros((2, 2))]])
    b_di = np.vstack([np.zeros((2, 2)), np.eye(2)])
    q = np.eye(4) if Q is None else Q
    r = np.eye(2) if R is None else R
    k, s = lqr_gain(a_di, b_di, q, r)
    vmin = _validate.positive("v_min", v_min)
    wmax = None if omega_max is None else _validate.positive("omega_max", omega_max)
    kj, gj = jnp.asarray(k), jnp.asarray(gl)

    def controller(t: Array, x: Array) -> tuple[Array, dict[str, Array]]:
        dt = x.dtype
        c, sn = jnp.cos(x[3]), jnp.sin(x[3])
        v = x[2]
        z = jnp.concatenate([x[:2] - gj.astype(dt), jnp.stack([v * c, v * sn])])
        mu = -(kj.astype(dt) @ z)
        sign = jnp.where(v >= 0, 1.0, -1.0).astype(dt)
        vs = sign * jnp.maximum(jnp.abs(v), vmin)
        a = c * mu[0] + sn * mu[1]
        w = (-sn * mu[0] + c * mu[1]) / vs
        if wmax is not None:
            w = jnp.clip(w, -wmax, wmax)
        return jnp.stack([a, w]), {"mu": mu}

    controller.gain = k  # type: ignore[attr-defined]
    controller.riccati = s  # type: ignore[attr-defined]
    return controller


__all__ = [
    "proportional_unicycle",
    "lqr_gain",
    "lqr",
    "linearize",
    "lqr_linearized",
    "lqr_unicycle",
]

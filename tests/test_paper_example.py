"""The paper's unicycle reach-avoid example (Listings 2-4) with ``cbfkit`` -> ``cbfkit_mj``.

Dynamics and nominal controller are written by hand exactly as the paper's ``codegen`` would
generate them (Listing 1), checked against :mod:`cbfkit_mj.systems`.

Integration-error bound allowed (forward Euler, step ``dt``, input held over the step). The QP
enforces ``db/dt >= -alpha b`` at every sampled state (``alpha = 10`` for the rectified obstacle
barrier ``b = h' + h``, ``1`` for the speed barrier ``s = 1 - v^2``), up to the QP residual
``r_k``. One Euler step gives ``b_{k+1} = b_k + dt b'_k + e_k`` with the Taylor remainder
``|e_k| <= dt^2 M / 2`` (``M`` the largest second derivative of ``b`` along the step), so
``b_{k+1} >= (1 - alpha dt) b_k - dt r_k - |e_k|`` and, by induction from ``b_0 >= 0``,

    b_k >= -(dt M / 2 + r) / alpha =: -eps_b            (first order in dt)

The position barrier ``h = |p - o|^2 - r^2`` is quadratic with identity Hessian in the position,
so one Euler step is exact up to ``+dt^2 v^2 >= 0``: ``h_{k+1} >= h_k + dt h'_k = (1 - dt) h_k +
dt b_k``, hence ``h_k >= -eps_b`` as well. For ``s``: ``s_{k+1} = s_k + dt s'_k - dt^2 a^2`` gives
``s_k >= -dt a_max^2 = -dt``. The test measures ``M`` and ``r`` on the runs (a-posteriori: the
bound uses only Taylor remainders and solver residuals, never the constraint it checks) and
asserts ``min b >= -eps_b``, ``min h >= -eps_b``, ``min s >= -dt``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cbfkit_mj.controllers.model_based.cbf_clf_controllers import vanilla_cbf_clf_qp_controller
from cbfkit_mj.controllers.model_based.cbf_clf_controllers.utils.rectify_relative_degree import (
    rectify_relative_degree,
)
from cbfkit_mj.controllers.utils.barrier_conditions.zeroing_barriers import linear_class_k
from cbfkit_mj.controllers.utils.certificate_packager import (
    certificate_package,
    concatenate_certificates,
)
from cbfkit_mj.estimators import naive
from cbfkit_mj.integration import forward_euler
from cbfkit_mj.sensors import perfect
from cbfkit_mj.simulation import simulator
from cbfkit_mj.systems import unicycle

DT = 1e-2
STEPS = 1000
XO, YO, R = 0.9, 1.0, 0.5
ALPHA_B, ALPHA_S = 10.0, 1.0


# ---------------------------------------------------------------- what codegen generates (by hand)
def plant():
    """``accel_unicycle/plant.py``: drift ``[v cos th, v sin th, 0, 0]``, ``g = [[0,0],[0,0],
    [1,0],[0,1]]``."""

    def dynamics(x):
        f = jnp.array([x[2] * jnp.cos(x[3]), x[2] * jnp.sin(x[3]), 0.0, 0.0])
        g = jnp.array([[0.0, 0.0], [0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
        return f, g

    return dynamics


def controller_1(kp, xg, yg):
    """``accel_unicycle/controllers/controller_1.py`` from the string of Listing 1."""

    def controller(t, x):
        thd = jnp.arctan2(yg - x[1], xg - x[0])
        theta_d = x[3] + jnp.arctan2(jnp.sin(thd - x[3]), jnp.cos(thd - x[3]))
        u = jnp.array(
            [
                kp * (jnp.linalg.norm(jnp.array([x[0] - xg, x[1] - yg])) - x[2]),
                kp * (theta_d - x[3]),
            ]
        )
        return u, {}

    return controller


def cbf(xo, yo, r):
    """``barrier_1.py``: ``(x - xo)^2 + (y - yo)^2 - r^2``."""

    def h(t, x):
        return (x[0] - xo) ** 2 + (x[1] - yo) ** 2 - r**2

    return h


def _cbf2(l):
    def h(t, x):
        return l**2 - x[2] ** 2

    return h


cbf2_package = certificate_package(_cbf2, n=4)  # ``barrier_2.py``


# ---------------------------------------------------------------- Listings 2-3 as written
@pytest.fixture(scope="module")
def example():
    initial_state = jnp.array([2.0, 2.0, 0.0, -3 * jnp.pi / 4])
    actuation_limits = jnp.array([1.0, jnp.pi])
    dynamics = plant()
    nominal_controller = controller_1(kp=1.0, xg=-2.0, yg=-2.0)

    cbf1_package = rectify_relative_degree(
        cbf(xo=0.9, yo=1.0, r=0.5), dynamics, len(initial_state), roots=-1.0 * jnp.ones((2,))
    )

    barriers = concatenate_certificates(
        cbf1_package(certificate_conditions=linear_class_k(10.0)),
        cbf2_package(certificate_conditions=linear_class_k(1.0), l=1.0),
    )
    controller = vanilla_cbf_clf_qp_controller(
        actuation_limits,
        nominal_controller,
        dynamics,
        barriers,
        p_mat=jnp.diag(jnp.array([1.0, 0.1])),
    )
    return {
        "x0": initial_state,
        "dynamics": dynamics,
        "controller": controller,
        "nominal": nominal_controller,
        "package": cbf1_package,
    }


def _b(x):
    """Rectified obstacle barrier ``b = h' + h`` in closed form, ``x (..., 4)``."""
    dx, dy = x[..., 0] - XO, x[..., 1] - YO
    h = dx**2 + dy**2 - R**2
    hdot = 2 * x[..., 2] * (dx * np.cos(x[..., 3]) + dy * np.sin(x[..., 3]))
    return h, hdot + h


def _b_dot(x, u):
    """``db/dt = L_f b + L_g b u`` in closed form, ``x (..., 4)``, ``u (..., 2)``."""
    dx, dy = x[..., 0] - XO, x[..., 1] - YO
    v, th = x[..., 2], x[..., 3]
    c, s = np.cos(th), np.sin(th)
    de = dx * c + dy * s
    dperp = -dx * s + dy * c
    lf = 2 * v**2 + 2 * v * de
    return lf + 2 * de * u[..., 0] + 2 * v * dperp * u[..., 1]


def _bound(x_before, x_after, u, residual):
    """a-posteriori ``eps_b`` of the module docstring from Taylor remainders and residuals."""
    _, b0 = _b(x_before)
    _, b1 = _b(x_after)
    rem = np.abs(b1 - b0 - DT * _b_dot(x_before, u))
    return (np.max(rem) + DT * np.max(residual)) / (ALPHA_B * DT)


def test_generated_models_match_library():
    """The hand-written 'generated' plant and controller equal cbfkit_mj.systems.unicycle."""
    dyn, ref = plant(), unicycle.plant()
    ctrl, ref_c = (
        controller_1(kp=1.0, xg=-2.0, yg=-2.0),
        unicycle.controller_1(kp=1.0, xg=-2.0, yg=-2.0),
    )
    xs = jax.random.normal(jax.random.key(3), (50, 4)) * 2.0
    for x in xs:
        f, g = dyn(x)
        fr, gr = ref(x)
        np.testing.assert_allclose(f, fr, atol=1e-6)
        np.testing.assert_allclose(g, gr, atol=0)
        np.testing.assert_allclose(ctrl(0.0, x)[0], ref_c(0.0, x)[0], atol=1e-5)


def test_rectified_barrier_is_paper_form(example):
    pkg = example["package"]
    assert pkg.relative_degree == 2
    assert pkg.coefficients == (1.0, 1.0)  # b = 1 * h + 1 * h'
    xs = np.asarray(jax.random.normal(jax.random.key(4), (20, 4)))
    for x in xs:
        np.testing.assert_allclose(
            pkg.function(0.0, jnp.asarray(x)), _b(x)[1], rtol=1e-5, atol=1e-5
        )


def test_reach_avoid_forward_invariance(example):
    x, u, z, p, dkeys, dvals = simulator.execute(
        x0=example["x0"],
        dt=1e-2,
        num_steps=1000,
        dynamics=example["dynamics"],
        integrator=forward_euler,
        controller=example["controller"],
        sensor=perfect,
        estimator=naive,
    )
    data = dict(zip(dkeys, dvals, strict=True))
    assert x.shape == (STEPS, 4) and u.shape == (STEPS, 2)
    assert np.all(np.isfinite(x)) and np.all(np.isfinite(u))
    assert np.all(data["status"] == 0)
    x_before = np.vstack([np.asarray(example["x0"])[None], x[:-1]])
    eps_b = _bound(x_before, x, u, data["residual"])
    h, b = _b(np.vstack([np.asarray(example["x0"])[None], x]))
    s = 1.0 - x[:, 2] ** 2
    # dt M / (2 alpha) with M <= 100 here (omega up to pi makes b'' ~ 2 v |d| omega^2 ~ 50)
    assert eps_b < 0.05
    assert b.min() >= -eps_b
    assert h.min() >= -eps_b
    assert s.min() >= -DT
    # the QP saw the same barrier values
    np.testing.assert_allclose(data["h"][:, 0], b[:-1], atol=1e-4)
    np.testing.assert_allclose(data["h"][:, 1], 1.0 - x_before[:, 2] ** 2, atol=1e-5)
    # the obstacle was actually in the way (the filter acted) ...
    assert np.max(np.abs(u - data["u_nom"])) > 0.1
    # ... and the goal is reached: the nominal law a = kp (d - v) approaches it exponentially
    d = np.hypot(x[:, 0] + 2.0, x[:, 1] + 2.0)
    assert d[-1] < 0.25 and d[-1] < 0.05 * np.hypot(4.0, 4.0)
    assert np.all(np.abs(u[:, 0]) <= 1.0 + 1e-6) and np.all(np.abs(u[:, 1]) <= np.pi + 1e-5)


def _safe_starts(key, n):
    """``n`` random starts with ``h >= 0``, ``b >= 0`` (the rectified cascade) and ``|v| <= 1``."""
    out = []
    while sum(len(o) for o in out) < n:
        key, k1 = jax.random.split(key)
        lo = np.array([-3.0, -3.0, -1.0, -np.pi])
        hi = np.array([3.0, 3.0, 1.0, np.pi])
        cand = np.asarray(jax.random.uniform(k1, (4 * n, 4), minval=lo, maxval=hi))
        h, b = _b(cand)
        out.append(cand[(h >= 0) & (b >= 0)])
    return np.concatenate(out)[:n]


def test_monte_carlo_safe_starts(example):
    x0s = _safe_starts(jax.random.key(11), 1000)
    x, u, z, p, dkeys, dvals = simulator.monte_carlo(
        x0s,
        DT,
        STEPS,
        example["dynamics"],
        forward_euler,
        example["controller"],
        perfect,
        naive,
        chunk_size=1000,
    )
    data = dict(zip(dkeys, dvals, strict=True))
    assert x.shape == (1000, STEPS, 4)
    assert np.all(np.isfinite(x))
    infeasible = int(np.sum(data["status"] != 0))
    x_before = np.concatenate([x0s[:, None], x[:, :-1]], axis=1)
    eps_b = _bound(x_before, x, u, data["residual"])
    h, b = _b(np.concatenate([x0s[:, None], x], axis=1))
    s = 1.0 - x[..., 2] ** 2
    assert infeasible == 0
    assert eps_b < 0.05
    assert np.sum(b.min(axis=1) < -eps_b) == 0
    assert np.sum(h.min(axis=1) < -eps_b) == 0
    assert np.sum(s.min(axis=1) < -DT) == 0

"""Certificates: autodiff Lie derivatives against hand-derived ones, conditions, the barrier and
Lyapunov libraries, relative-degree detection and rectification."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cbfkit_mj.certificates import (
    CertificateCollection,
    RectifiedPackage,
    certificate_package,
    circle_obstacle,
    concatenate_certificates,
    cubic_class_k,
    ellipse_obstacle,
    exponential_barrier,
    exponential_lyapunov,
    finite_time_lyapunov,
    fixed_time_lyapunov,
    future_focused,
    generic_class_k,
    goal_distance,
    half_plane,
    linear_class_k,
    moving_obstacle,
    num_certificates,
    power_class_k,
    quadratic_lyapunov,
    reciprocal_barrier,
    rectangle_corridor,
    rectify_relative_degree,
    relative_degree,
    speed_limit,
    tanh_class_k,
    zeroing_barrier,
)
from cbfkit_mj.systems import dynamic_unicycle, kinematic_unicycle

XO, YO, R = 0.9, 1.0, 0.5


def _triple_integrator(x):
    """``x''' = u`` as a chain ``[p, v, a]``, ``u`` scalar."""
    f = jnp.stack([x[1], x[2], jnp.zeros_like(x[0])])
    g = jnp.array([[0.0], [0.0], [1.0]], dtype=x.dtype)
    return f, g


def _states(key, n, count, scale=2.0, dtype=jnp.float64):
    return jax.random.normal(key, (count, n), dtype=dtype) * scale


# ---------------------------------------------------------------- Lie derivatives (closed forms)
def _vm(fn, xs, ts=None):
    """``fn(t, x)`` over a batch of states ``xs (B, n)`` (and times ``ts (B,)``), one jit."""
    ts = jnp.zeros(xs.shape[0], xs.dtype) if ts is None else ts
    return np.asarray(jax.jit(jax.vmap(fn))(ts, xs))


def test_lie_derivatives_match_hand_derived_on_dynamic_unicycle():
    with jax.enable_x64(True):
        dyn = dynamic_unicycle()
        obst = certificate_package(lambda: circle_obstacle((XO, YO), R), n=4)(linear_class_k(1.0))
        speed = certificate_package(lambda: speed_limit(1.0), n=4)(linear_class_k(1.0))
        pkg = rectify_relative_degree(circle_obstacle((XO, YO), R), dyn, 4, roots=[-1.0, -1.0])
        rect = pkg(linear_class_k(10.0))
        xs = _states(jax.random.key(0), 4, 200)
        f, g = jax.vmap(dyn)(xs)
        f, g = np.asarray(f), np.asarray(g)
        xn = np.asarray(xs)
        px, py, v, th = xn.T
        dx, dy = px - XO, py - YO
        c, s = np.cos(th), np.sin(th)
        zero = np.zeros_like(px)
        lie = lambda grad, vec: np.einsum("bn,bn->b", grad, vec)
        lg = lambda grad: np.einsum("bn,bnm->bm", grad, g)
        # obstacle h = dx^2 + dy^2 - r^2: grad (2dx, 2dy, 0, 0), L_f h = 2 v (dx c + dy s)
        grad = _vm(obst.jacobians[0], xs)
        np.testing.assert_allclose(
            grad, np.stack([2 * dx, 2 * dy, zero, zero], 1), rtol=1e-12, atol=1e-12
        )
        np.testing.assert_allclose(lie(grad, f), 2 * v * (dx * c + dy * s), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(lg(grad), 0.0, atol=1e-14)
        np.testing.assert_allclose(
            _vm(obst.hessians[0], xs),
            np.broadcast_to(np.diag([2.0, 2, 0, 0]), (200, 4, 4)),
            atol=1e-12,
        )
        assert np.all(_vm(obst.partials[0], xs) == 0.0)
        # speed limit 1 - v^2: L_f = 0, L_g = (-2v, 0)
        gs = _vm(speed.jacobians[0], xs)
        np.testing.assert_allclose(lie(gs, f), 0.0, atol=1e-14)
        np.testing.assert_allclose(lg(gs), np.stack([-2 * v, zero], 1), rtol=1e-12, atol=1e-14)
        # rectified b = h' + h = 2 v (d.e) + |d|^2 - r^2:
        # L_f b = 2 v^2 + 2 v (d.e), L_g b = (2 d.e, 2 v d.e_perp)
        de, dperp = dx * c + dy * s, -dx * s + dy * c
        np.testing.assert_allclose(
            _vm(rect.functions[0], xs), 2 * v * de + dx**2 + dy**2 - R**2, rtol=1e-12, atol=1e-12
        )
        gb = _vm(rect.jacobians[0], xs)
        np.testing.assert_allclose(lie(gb, f), 2 * v**2 + 2 * v * de, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(
            lg(gb), np.stack([2 * de, 2 * v * dperp], 1), rtol=1e-10, atol=1e-12
        )


def test_time_partial_and_lie_derivative_of_moving_obstacle():
    with jax.enable_x64(True):
        c0, vel = np.array([0.5, -1.0]), np.array([0.3, 0.2])
        pkg = certificate_package(lambda: moving_obstacle(c0, vel, 0.4, t0=1.0), n=3)
        col = pkg(linear_class_k(1.0))
        dyn = kinematic_unicycle()
        xs = _states(jax.random.key(1), 3, 100)
        ts = jnp.linspace(0.0, 3.0, 100)
        xn, tn = np.asarray(xs), np.asarray(ts)
        d = xn[:, :2] - (c0 + vel * (tn[:, None] - 1.0))
        np.testing.assert_allclose(
            _vm(col.functions[0], xs, ts), np.sum(d * d, 1) - 0.16, rtol=1e-12
        )
        np.testing.assert_allclose(
            _vm(col.partials[0], xs, ts), -2 * d @ vel, rtol=1e-10, atol=1e-12
        )
        _, g = jax.vmap(dyn)(xs)
        lg = np.einsum("bn,bnm->bm", _vm(col.jacobians[0], xs, ts), np.asarray(g))
        th = xn[:, 2]
        want = np.stack([2 * (d[:, 0] * np.cos(th) + d[:, 1] * np.sin(th)), 0 * th], 1)
        np.testing.assert_allclose(lg, want, rtol=1e-10, atol=1e-12)


def test_library_barriers_closed_forms():
    with jax.enable_x64(True):
        xs = _states(jax.random.key(2), 4, 200)
        ell = ellipse_obstacle((1.0, -0.5), (2.0, 0.5), angle=0.3)
        hp = half_plane((1.0, -2.0), 0.7)
        box = rectangle_corridor(-1.0, 2.0, -1.5, 1.0, sharpness=30.0)
        ct, st = math.cos(0.3), math.sin(0.3)
        p = np.asarray(xs)[:, :2]
        q = (p - np.array([1.0, -0.5])) @ np.array([[ct, st], [-st, ct]]).T
        np.testing.assert_allclose(
            _vm(ell, xs), (q[:, 0] / 2) ** 2 + (q[:, 1] / 0.5) ** 2 - 1, rtol=1e-10, atol=1e-12
        )
        np.testing.assert_allclose(_vm(hp, xs), p[:, 0] - 2 * p[:, 1] - 0.7, rtol=1e-12, atol=1e-12)
        walls = np.stack([p[:, 0] + 1.0, 2.0 - p[:, 0], p[:, 1] + 1.5, 1.0 - p[:, 1]], 1)
        hb = _vm(box, xs)
        assert np.all(hb <= walls.min(1) + 1e-12)
        assert np.all(hb >= walls.min(1) - math.log(4.0) / 30.0 - 1e-12)
        np.testing.assert_allclose(
            hb, -np.log(np.sum(np.exp(-30 * walls), 1)) / 30, rtol=1e-9, atol=1e-12
        )


def test_future_focused_names_are_reexported():
    h = future_focused(2.0, 0.5)
    x = jnp.array([0.0, 0.0, 0.2, 0.0, 3.0, 0.0, -0.2, 0.0])
    assert float(h(0.0, x)) < 3.0**2  # closing in: the minimum over the horizon is smaller


# ---------------------------------------------------------------- conditions
def test_conditions_values_and_class_k_properties():
    hs = np.linspace(-3, 3, 61)
    cases = [
        (linear_class_k(2.0), 2 * hs),
        (cubic_class_k(0.5), 0.5 * hs**3),
        (power_class_k(1.5, 0.5), 1.5 * np.sign(hs) * np.sqrt(np.abs(hs))),
        (tanh_class_k(2.0, 0.5), 2 * np.tanh(hs / 0.5)),
        (zeroing_barrier(3.0), 3 * hs),
        (reciprocal_barrier(0.7), 0.7 * hs**3),
        (exponential_barrier([-1.0, -4.0]), 4 * hs),
    ]
    for alpha, want in cases:
        got = np.array([float(alpha(jnp.float32(h))) for h in hs])
        np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5)
        assert abs(float(alpha(jnp.float32(0.0)))) == 0.0
        assert np.all(np.diff(got) >= 0)
    vs = np.linspace(0, 3, 31)
    np.testing.assert_allclose([float(exponential_lyapunov(2.0)(v)) for v in vs], 2 * vs, rtol=1e-6)
    np.testing.assert_allclose(
        [float(finite_time_lyapunov(1.0, 0.5)(v)) for v in vs], np.sqrt(vs), rtol=1e-5, atol=1e-6
    )
    np.testing.assert_allclose(
        [float(fixed_time_lyapunov(1, 2, 0.5, 2)(v)) for v in vs],
        np.sqrt(vs) + 2 * vs**2,
        rtol=1e-5,
        atol=1e-6,
    )
    assert float(finite_time_lyapunov(1.0, 0.5)(jnp.float32(-1.0))) == 0.0


@pytest.mark.parametrize(
    "make, field",
    [
        (lambda: linear_class_k(-1.0), "alpha"),
        (lambda: linear_class_k(0.0), "alpha"),
        (lambda: cubic_class_k(float("nan")), "alpha"),
        (lambda: tanh_class_k(1.0, width=0.0), "width"),
        (lambda: finite_time_lyapunov(1.0, 1.5), "e"),
        (lambda: fixed_time_lyapunov(1.0, 1.0, 0.5, 0.9), "e2"),
        (lambda: exponential_barrier([-1.0, 0.5]), "roots"),
        (lambda: generic_class_k(lambda h: h + 1.0), "alpha"),
        (lambda: generic_class_k(lambda h: -h), "alpha"),
        (lambda: circle_obstacle((0.0, 0.0), -1.0), "radius"),
        (lambda: circle_obstacle((0.0, 0.0, 1.0), 1.0), "indices"),
        (lambda: ellipse_obstacle((0.0, 0.0), (1.0, 0.0)), "semi_axes"),
        (lambda: half_plane((0.0, 0.0), 1.0), "normal"),
        (lambda: rectangle_corridor(1.0, 0.0, 0.0, 1.0), "xmax"),
        (lambda: speed_limit(0.0), "v_max"),
        (lambda: moving_obstacle((0.0, 0.0), (1.0,), 1.0), "velocity"),
        (lambda: goal_distance((0.0, 0.0), radius=-1.0), "radius"),
        (lambda: quadratic_lyapunov([[1.0, 2.0], [0.0, 1.0]]), "p_mat"),
        (lambda: quadratic_lyapunov([[1.0, 0.0], [0.0, -1.0]]), "p_mat"),
    ],
)
def test_bad_parameters_raise_value_error_naming_the_field(make, field):
    with pytest.raises(ValueError, match=field):
        make()


# ---------------------------------------------------------------- packages
def test_certificate_package_binds_parameters_and_concatenates():
    def factory(l):
        return lambda t, x: l**2 - x[2] ** 2

    pkg = certificate_package(factory, n=4)
    a = pkg(certificate_conditions=linear_class_k(1.0), l=1.0)
    b = pkg(certificate_conditions=cubic_class_k(2.0), l=2.0)
    assert isinstance(a, CertificateCollection) and num_certificates(a) == 1
    both = concatenate_certificates(a, None, b)
    assert num_certificates(both) == 2 and all(len(f) == 2 for f in both)
    x = jnp.array([0.0, 0.0, 0.5, 0.0])
    assert float(both.functions[0](0.0, x)) == pytest.approx(0.75)
    assert float(both.functions[1](0.0, x)) == pytest.approx(3.75)
    assert float(both.conditions[1](jnp.float32(2.0))) == pytest.approx(16.0)
    # jit / vmap over states
    xs = jnp.zeros((7, 4)).at[:, 2].set(jnp.linspace(-1, 1, 7))
    vals = jax.jit(jax.vmap(lambda x: both.functions[0](0.0, x)))(xs)
    np.testing.assert_allclose(vals, 1 - np.linspace(-1, 1, 7) ** 2, atol=1e-6)
    grads = jax.vmap(lambda x: both.jacobians[1](0.0, x))(xs)
    np.testing.assert_allclose(grads[:, 2], -2 * np.linspace(-1, 1, 7), atol=1e-6)


def test_certificate_package_errors():
    with pytest.raises(ValueError, match="n must"):
        certificate_package(lambda: lambda t, x: x[0], n=0)
    pkg = certificate_package(lambda l: lambda t, x: l - x[0], n=2)
    with pytest.raises(ValueError, match="parameters"):
        pkg(linear_class_k(1.0), wrong=1.0)
    with pytest.raises(ValueError, match="scalar"):
        certificate_package(lambda: lambda t, x: x, n=2)(linear_class_k(1.0))
    with pytest.raises(ValueError, match="certificate_conditions"):
        pkg("not callable", l=1.0)
    with pytest.raises(ValueError, match="CertificateCollection"):
        concatenate_certificates((1, 2))


def test_lyapunov_library():
    with jax.enable_x64(True):
        v = goal_distance((1.0, -2.0), radius=0.5)
        pm = np.array([[2.0, 0.5], [0.5, 1.0]])
        q = quadratic_lyapunov(pm, x_ref=(1.0, 1.0))
        xs = _states(jax.random.key(5), 3, 50)
        p = np.asarray(xs)[:, :2]
        np.testing.assert_allclose(_vm(v, xs), np.sum((p - [1, -2]) ** 2, 1) - 0.25, rtol=1e-12)
        e = p - 1.0
        np.testing.assert_allclose(
            _vm(q, xs[:, :2]), np.einsum("bi,ij,bj->b", e, pm, e), rtol=1e-12
        )


# ---------------------------------------------------------------- relative degree
def test_relative_degree_detection():
    dyn4 = dynamic_unicycle()
    obst = circle_obstacle((XO, YO), R)
    assert relative_degree(obst, dyn4, 4) == 2
    assert relative_degree(speed_limit(1.0), dyn4, 4) == 1
    assert relative_degree(obst, kinematic_unicycle(), 3) == 1
    assert relative_degree(lambda t, x: x[0] - 1.0, _triple_integrator, 3) == 3
    # another key gives the same answer (structural zeros are exact)
    assert relative_degree(obst, dyn4, 4, key=jax.random.key(123), num_samples=8) == 2
    # the input never reaches x[1] of [x0' = u, x1' = 0]
    never = lambda x: (jnp.zeros(2, x.dtype), jnp.array([[1.0], [0.0]], x.dtype))
    with pytest.raises(ValueError, match="relative degree"):
        relative_degree(lambda t, x: x[1], never, 2)


def test_rectify_exponential_cascade_coefficients():
    with jax.enable_x64(True):
        pkg = rectify_relative_degree(
            lambda t, x: x[0] - 1.0, _triple_integrator, 3, roots=[-1.0, -2.0]
        )
        assert isinstance(pkg, RectifiedPackage)
        assert pkg.relative_degree == 3 and pkg.form == "exponential"
        # (s + 1)(s + 2) = s^2 + 3 s + 2: b = a + 3 v + 2 (p - 1)
        assert pkg.coefficients == pytest.approx((2.0, 3.0, 1.0))
        assert pkg.default_condition is None
        with pytest.raises(ValueError, match="certificate_conditions"):
            pkg()
        col = pkg(linear_class_k(5.0))
        xs = _states(jax.random.key(6), 3, 50)
        p, v, a = np.asarray(xs).T
        np.testing.assert_allclose(
            _vm(col.functions[0], xs), a + 3 * v + 2 * (p - 1), rtol=1e-12, atol=1e-12
        )
        _, g = jax.vmap(_triple_integrator)(xs)
        lg = np.einsum("bn,bnm->bm", _vm(col.jacobians[0], xs), np.asarray(g))
        np.testing.assert_allclose(lg, 1.0, rtol=1e-12)
        nu = np.stack([_vm(c, xs) for c in pkg.cascade], 1)
        np.testing.assert_allclose(
            nu, np.stack([p - 1, v + (p - 1), a + 3 * v + 2 * (p - 1)], 1), rtol=1e-12, atol=1e-12
        )


def test_rectify_default_condition_and_relative_degree_one():
    dyn = dynamic_unicycle()
    pkg = rectify_relative_degree(circle_obstacle((XO, YO), R), dyn, 4, roots=[-1.0, -3.0])
    col = pkg()  # the last root fixes alpha(b) = 3 b
    assert float(col.conditions[0](jnp.float32(2.0))) == pytest.approx(6.0)
    # relative degree one: the function is kept as it is
    sp = rectify_relative_degree(speed_limit(1.0), dyn, 4)
    assert sp.relative_degree == 1 and len(sp.cascade) == 1
    x = jnp.array([0.0, 0.0, 0.3, 0.0])
    assert float(sp(linear_class_k(1.0)).functions[0](0.0, x)) == pytest.approx(0.91)
    with pytest.raises(ValueError, match="roots"):
        rectify_relative_degree(circle_obstacle((XO, YO), R), dyn, 4, roots=[-1.0, -1.0, -1.0])
    with pytest.raises(ValueError, match="roots"):
        rectify_relative_degree(circle_obstacle((XO, YO), R), dyn, 4, roots=[1.0])
    with pytest.raises(ValueError, match="form"):
        rectify_relative_degree(circle_obstacle((XO, YO), R), dyn, 4, form="quadratic")
    with pytest.raises(ValueError, match="parameters"):
        pkg(linear_class_k(1.0), r=1.0)


def test_rectify_high_order_with_nonlinear_class_k():
    with jax.enable_x64(True):
        dyn = dynamic_unicycle()
        alpha = lambda s: 2.0 * s + s**3
        pkg = rectify_relative_degree(
            circle_obstacle((XO, YO), R), dyn, 4, form="high-order", class_k=[alpha]
        )
        assert pkg.form == "high-order" and pkg.coefficients == ()
        xs = _states(jax.random.key(7), 4, 50)
        px, py, v, th = np.asarray(xs).T
        dx, dy = px - XO, py - YO
        h = dx**2 + dy**2 - R**2
        hdot = 2 * v * (dx * np.cos(th) + dy * np.sin(th))
        np.testing.assert_allclose(_vm(pkg.function, xs), hdot + alpha(h), rtol=1e-10, atol=1e-10)
        inside = _vm(lambda t, x: pkg.in_safe_set(t, x), xs)
        np.testing.assert_array_equal(inside, (h >= 0) & (hdot + alpha(h) >= 0))

"""Model library: f, g against hand-written closed forms; controllers; model classes."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cbfkit_mj import estimators, integration, sensors
from cbfkit_mj import simulator as sim
from cbfkit_mj.systems import (
    bicycle,
    double_integrator,
    models,
    omnidirectional,
    single_integrator,
    unicycle,
    van_der_pol,
)

RNG = np.random.default_rng(1234)
N_STATES = 20


def _fg(dyn, x):
    f, g = jax.jit(dyn)(jnp.asarray(x, jnp.float32))
    return np.asarray(f, float), np.asarray(g, float)


def _states(n, scale=2.0):
    return RNG.uniform(-scale, scale, size=(N_STATES, n))


# ----------------------------------------------------------------------------- closed forms


def test_single_integrator_closed_form():
    for dim in (1, 2, 3):
        dyn = single_integrator.single_integrator(dim)
        for x in _states(dim):
            f, g = _fg(dyn, x)
            np.testing.assert_array_equal(f, np.zeros(dim))
            np.testing.assert_array_equal(g, np.eye(dim))


def test_double_integrator_closed_form():
    dyn = double_integrator.double_integrator(2)
    for x in _states(4):
        f, g = _fg(dyn, x)
        np.testing.assert_allclose(f, [x[2], x[3], 0.0, 0.0], rtol=1e-6)
        np.testing.assert_array_equal(g, [[0, 0], [0, 0], [1, 0], [0, 1]])


def test_kinematic_unicycle_closed_form():
    dyn = unicycle.kinematic_unicycle()
    for x in _states(3, 4.0):
        f, g = _fg(dyn, x)
        np.testing.assert_array_equal(f, np.zeros(3))
        want = [[np.cos(x[2]), 0.0], [np.sin(x[2]), 0.0], [0.0, 1.0]]
        np.testing.assert_allclose(g, want, atol=1e-6)


def test_dynamic_unicycle_closed_form():
    dyn = unicycle.dynamic_unicycle()
    assert unicycle.plant is not None and unicycle.accel_unicycle is unicycle.dynamic_unicycle
    for x in _states(4, 4.0):
        f, g = _fg(dyn, x)
        v, th = x[2], x[3]
        np.testing.assert_allclose(f, [v * np.cos(th), v * np.sin(th), 0.0, 0.0], atol=1e-5)
        np.testing.assert_array_equal(g, [[0, 0], [0, 0], [1, 0], [0, 1]])
    f2, g2 = _fg(unicycle.plant(), x)
    np.testing.assert_array_equal(f2, f)


@pytest.mark.parametrize("lr", [0.0, 0.3])
def test_kinematic_bicycle_closed_form(lr):
    L = 0.8
    dyn = bicycle.kinematic_bicycle(wheelbase=L, lr=lr)
    for x in _states(5, 1.2):
        f, g = _fg(dyn, x)
        v, th, de = x[2], x[3], x[4]
        beta = np.arctan(lr / L * np.tan(de))
        want = [
            v * np.cos(th + beta),
            v * np.sin(th + beta),
            0.0,
            v * np.cos(beta) * np.tan(de) / L,
            0.0,
        ]
        np.testing.assert_allclose(f, want, atol=1e-5)
        gw = np.zeros((5, 2))
        gw[2, 0] = gw[4, 1] = 1.0
        np.testing.assert_array_equal(g, gw)
        if lr > 0:  # the CoG form also equals v sin(beta) / lr
            np.testing.assert_allclose(f[3], v * np.sin(beta) / lr, atol=1e-5)


def test_omnidirectional_closed_form():
    dyn = omnidirectional.omnidirectional()
    for x in _states(3, 4.0):
        f, g = _fg(dyn, x)
        c, s = np.cos(x[2]), np.sin(x[2])
        np.testing.assert_array_equal(f, np.zeros(3))
        np.testing.assert_allclose(g, [[c, -s, 0], [s, c, 0], [0, 0, 1]], atol=1e-6)


def test_van_der_pol_closed_form():
    mu = 1.7
    dyn = van_der_pol.van_der_pol(mu)
    for x in _states(2, 3.0):
        f, g = _fg(dyn, x)
        np.testing.assert_allclose(
            f, [x[1], mu * (1 - x[0] ** 2) * x[1] - x[0]], rtol=1e-5, atol=1e-5
        )
        np.testing.assert_array_equal(g, [[0.0], [1.0]])
    a, b = van_der_pol.linearization(mu)
    jac = np.asarray(jax.jacfwd(lambda x: dyn(x)[0])(jnp.zeros(2)))
    np.testing.assert_allclose(jac, a, atol=1e-6)


def test_linear_matrices_match_dynamics():
    for mod, n, m in ((single_integrator, 2, 2), (double_integrator, 4, 2)):
        a, b = mod.matrices(2)
        dyn = mod.plant(2)
        for x in _states(n):
            u = RNG.normal(size=m)
            f, g = _fg(dyn, x)
            np.testing.assert_allclose(f + g @ u, a @ x + b @ u, rtol=1e-5, atol=1e-6)


def test_bad_parameters_raise():
    with pytest.raises(ValueError, match="wheelbase"):
        bicycle.kinematic_bicycle(wheelbase=0.0)
    with pytest.raises(ValueError, match="lr"):
        bicycle.kinematic_bicycle(wheelbase=1.0, lr=2.0)
    with pytest.raises(ValueError, match="mu"):
        van_der_pol.van_der_pol(-1.0)
    with pytest.raises(ValueError, match="dim"):
        single_integrator.single_integrator(0)
    with pytest.raises(ValueError, match="kp"):
        unicycle.dynamic_goal_controller(kp=-1.0)


# ----------------------------------------------------------------------------- exact flows


def _rk4_rollout(dyn, x0, u, dt, steps):
    def body(x, _):
        return integration.runge_kutta_4(x, lambda xx: dyn(xx)[0] + dyn(xx)[1] @ u, dt), None

    return jax.lax.scan(body, x0, None, length=steps)[0]


def test_flows_match_integration():
    with jax.enable_x64(True):
        cases = [
            (
                unicycle.kinematic_unicycle(),
                unicycle.kinematic_flow,
                np.array([0.3, -0.2, 0.7]),
                np.array([0.8, -1.3]),
            ),
            (
                omnidirectional.omnidirectional(),
                omnidirectional.flow,
                np.array([0.3, -0.2, 0.7]),
                np.array([0.5, -0.4, 0.9]),
            ),
            (
                double_integrator.double_integrator(2),
                double_integrator.flow,
                np.array([0.3, -0.2, 1.0, 0.5]),
                np.array([0.4, -0.6]),
            ),
            (
                single_integrator.single_integrator(2),
                single_integrator.flow,
                np.array([0.3, -0.2]),
                np.array([0.4, -0.6]),
            ),
        ]
        for dyn, flow, x0, u in cases:
            x0j, uj = jnp.asarray(x0), jnp.asarray(u)
            num = _rk4_rollout(dyn, x0j, uj, 0.01, 200)
            np.testing.assert_allclose(num, flow(x0j, uj, 2.0), atol=1e-9)
        dyn = unicycle.dynamic_unicycle()
        x0 = jnp.asarray([0.3, -0.2, 0.6, 0.7])
        num = _rk4_rollout(dyn, x0, jnp.asarray([0.0, -1.1]), 0.01, 200)
        np.testing.assert_allclose(num, unicycle.dynamic_flow(x0, -1.1, 2.0), atol=1e-9)
        # omega -> 0 limit is the straight line
        np.testing.assert_allclose(
            unicycle.kinematic_flow(jnp.asarray([0.0, 0.0, 0.5]), jnp.asarray([1.0, 0.0]), 2.0),
            [2 * np.cos(0.5), 2 * np.sin(0.5), 0.5],
            atol=1e-12,
        )


def test_van_der_pol_closed_loop_is_linear():
    """Under the feedback-linearising law the closed loop is x' = A_cl x: compare with expm."""
    from scipy.linalg import expm

    with jax.enable_x64(True):
        mu, k1, k2 = 1.5, 2.0, 3.0
        dyn = van_der_pol.van_der_pol(mu)
        ctrl = van_der_pol.stabilizing_controller(mu, k1, k2)
        x0 = np.array([1.5, -0.5])

        def field(x):
            f, g = dyn(x)
            return f + g @ ctrl(0.0, x)[0]

        def body(x, _):
            return integration.runge_kutta_4(x, field, 0.01), None

        xt = jax.lax.scan(body, jnp.asarray(x0), None, length=300)[0]
        want = expm(van_der_pol.closed_loop_matrix(k1, k2) * 3.0) @ x0
        np.testing.assert_allclose(xt, want, atol=1e-8)


# ----------------------------------------------------------------------------- controllers


@pytest.mark.parametrize(
    "name,dyn,ctrl,x0,goal,steps",
    [
        (
            "single",
            single_integrator.plant(2),
            single_integrator.goal_controller([1.0, -1.0]),
            [0.0, 0.0],
            [1.0, -1.0],
            800,
        ),
        (
            "double",
            double_integrator.plant(2),
            double_integrator.goal_controller([1.0, -1.0], kp=1.0, kd=2.0),
            [0.0, 0.0, 0.0, 0.0],
            [1.0, -1.0],
            1500,
        ),
        (
            "kin_unicycle",
            unicycle.kinematic_unicycle(),
            unicycle.kinematic_goal_controller(1.0, -1.0),
            [0.0, 0.0, 2.0],
            [1.0, -1.0],
            1500,
        ),
        (
            "dyn_unicycle",
            unicycle.dynamic_unicycle(),
            unicycle.dynamic_goal_controller(kp=1.0, xg=-2.0, yg=-2.0),
            [2.0, 2.0, 0.0, -3 * np.pi / 4],
            [-2.0, -2.0],
            1500,
        ),
        (
            "bicycle",
            bicycle.kinematic_bicycle(1.0),
            bicycle.goal_controller(3.0, 2.0),
            [0.0, 0.0, 0.0, 0.0, 0.0],
            [3.0, 2.0],
            1500,
        ),
        (
            "omni",
            omnidirectional.omnidirectional(),
            omnidirectional.goal_controller(1.0, -1.0, 0.5),
            [0.0, 0.0, 2.0],
            [1.0, -1.0],
            1500,
        ),
    ],
)
def test_goal_controllers_reach_goal(name, dyn, ctrl, x0, goal, steps):
    x, u, z, p, dkeys, dvals = sim.execute(
        x0=np.asarray(x0),
        dt=0.01,
        num_steps=steps,
        dynamics=dyn,
        integrator=integration.forward_euler,
        controller=ctrl,
        sensor=sensors.perfect,
        estimator=estimators.naive,
    )
    assert np.all(np.isfinite(x))
    d = dvals[dkeys.index("distance")]
    assert d[-1] < 0.1 * d[0], (name, d[0], d[-1])
    assert np.linalg.norm(x[-1, :2] - np.asarray(goal)) < 0.25


def test_van_der_pol_controller_stabilises():
    mu = 1.0
    x, *_, dkeys, dvals = sim.execute(
        np.array([2.0, 0.0]),
        0.01,
        1000,
        van_der_pol.van_der_pol(mu),
        integration.runge_kutta_4,
        van_der_pol.stabilizing_controller(mu),
        sensors.perfect,
        estimators.naive,
    )
    assert np.linalg.norm(x[-1]) < 1e-2
    # without control the oscillator approaches its limit cycle (amplitude ~ 2)
    zero = lambda t, x: (jnp.zeros(1, x.dtype), {})
    x_free, *_ = sim.execute(
        np.array([0.1, 0.0]),
        0.01,
        3000,
        van_der_pol.van_der_pol(mu),
        integration.runge_kutta_4,
        zero,
        sensors.perfect,
        estimators.naive,
    )
    assert 1.9 < np.abs(x_free[-1000:, 0]).max() < 2.1


# ----------------------------------------------------------------------------- model classes


def test_disturbed_ode_samples_fill_the_hypercube():
    dyn = unicycle.dynamic_unicycle()
    M = np.array([[1.0, 0.0], [0.0, 1.0], [0.0, 0.0], [0.5, 0.5]])
    model = models.disturbed_ode(dyn, M, [0.2, 0.1])
    x, u = jnp.ones(4), jnp.zeros(2)
    f, g = dyn(x)
    sample = model.perturbation()(x, u, f, g)
    keys = jax.random.split(jax.random.PRNGKey(3), 4000)
    w = np.asarray(jax.vmap(sample)(keys))
    # M w with w in the box: first two rows are w itself
    assert np.all(np.abs(w[:, 0]) <= 0.2 + 1e-7) and np.all(np.abs(w[:, 1]) <= 0.1 + 1e-7)
    assert np.abs(w[:, 0]).max() > 0.19 and np.abs(w[:, 1]).max() > 0.095
    np.testing.assert_allclose(w[:, 3], 0.5 * (w[:, 0] + w[:, 1]), atol=1e-6)
    np.testing.assert_array_equal(w[:, 2], 0.0)
    np.testing.assert_allclose(np.abs(w).max(0), model.disturbance_bound(), rtol=0.05)
    vf = model.vector_field(x, u, jnp.array([0.2, -0.1]))
    np.testing.assert_allclose(vf, np.asarray(f) + M @ [0.2, -0.1], atol=1e-6)
    with pytest.raises(ValueError, match="w_max"):
        models.disturbed_ode(dyn, M, [0.1, -0.1])
    with pytest.raises(ValueError, match="w_max"):
        models.disturbed_ode(dyn, M, [0.1, 0.1, 0.1])


def test_sde_generator_closed_form():
    """L h for h = |x|^2 with constant diffusion S: 2 x.(f + g u) + tr(S^T S)."""
    S = np.array([[0.1, 0.0], [0.2, 0.3], [0.0, 0.0], [0.0, 0.05]])
    model = models.sde(unicycle.dynamic_unicycle(), S)
    x = jnp.asarray([0.5, -1.0, 0.7, 0.3])
    u = jnp.asarray([0.2, -0.4])
    got = model.generator(lambda z: z @ z, x, u)
    want = 2 * np.asarray(x) @ np.asarray(model.drift(x, u)) + np.trace(S.T @ S)
    np.testing.assert_allclose(got, want, rtol=1e-5)


def test_partial_observation_noise_statistics():
    C = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0]])
    R = np.array([[0.04, 0.01], [0.01, 0.09]])
    model = models.partial_observation(unicycle.dynamic_unicycle(), C, R)
    x = jnp.asarray([1.0, 2.0, 0.5, 0.1])
    ys = np.asarray(
        jax.vmap(lambda k: model.observe(x, k))(jax.random.split(jax.random.PRNGKey(0), 20000))
    )
    np.testing.assert_allclose(ys.mean(0), [1.0, 2.0], atol=0.01)
    np.testing.assert_allclose(np.cov(ys.T), R, atol=0.004)
    with pytest.raises(ValueError, match="R"):
        models.partial_observation(unicycle.dynamic_unicycle(), C, np.eye(3))


# ----------------------------------------------------------------------------- public names


#: every model of the library: its factory's name in cbfkit_mj.systems, arguments, (n, m)
FACTORIES = {
    "single_integrator": ((2,), (2, 2)),
    "double_integrator": ((2,), (4, 2)),
    "omnidirectional": ((), (3, 3)),
    "kinematic_unicycle": ((), (3, 2)),
    "dynamic_unicycle": ((), (4, 2)),
    "kinematic_bicycle": ((1.0,), (5, 2)),
    "van_der_pol": ((1.0,), (2, 1)),
}


@pytest.mark.parametrize("name", sorted(FACTORIES))
def test_every_model_is_a_factory_function_in_systems(name):
    import inspect

    import cbfkit_mj as cm

    factory = getattr(cm.systems, name)
    assert inspect.isfunction(factory), f"cm.systems.{name} is {type(factory).__name__}"
    assert name in cm.systems.__all__
    args, (n, m) = FACTORIES[name]
    f, g = _fg(factory(*args), np.full(n, 0.3))
    assert f.shape == (n,) and g.shape == (n, m)


def test_modules_stay_reachable_by_their_path():
    import importlib
    import types

    import cbfkit_mj as cm

    for name in ("single_integrator", "double_integrator", "omnidirectional", "van_der_pol"):
        module = importlib.import_module(f"cbfkit_mj.systems.{name}")
        assert isinstance(module, types.ModuleType)
        factory = getattr(cm.systems, name)
        assert getattr(module, name) is factory
        # the module's public names are reachable from the factory too
        for attr in module.__all__:
            assert getattr(factory, attr) is getattr(module, attr), (name, attr)
        assert getattr(cm.systems, f"{name}_dynamics") is factory
    from cbfkit_mj.systems.double_integrator import goal_controller

    assert cm.systems.double_integrator.goal_controller is goal_controller
    # the families with several models stay modules, as in the README's tour
    assert isinstance(cm.systems.unicycle, types.ModuleType)
    assert isinstance(cm.systems.bicycle, types.ModuleType)
    assert callable(cm.systems.unicycle.dynamic_goal_controller(kp=1.0, xg=-2.0, yg=-2.0))
    assert cm.systems.dynamic_unicycle is cm.systems.unicycle.dynamic_unicycle


def test_every_public_name_resolves():
    import cbfkit_mj as cm

    assert [n for n in cm.systems.__all__ if getattr(cm.systems, n, None) is None] == []

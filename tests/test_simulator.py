"""Simulator: the paper's Listing 4, step convention, compile cache, Monte Carlo == loop of
execute, determinism, and argument errors."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cbfkit_mj import estimators, integration, perturbations, sensors, simulator
from cbfkit_mj.systems import unicycle

X0 = np.array([2.0, 2.0, 0.0, -3 * np.pi / 4])
DYN = unicycle.dynamic_unicycle()
CTRL = unicycle.dynamic_goal_controller(kp=1.0, xg=-2.0, yg=-2.0)
M = np.array([[0.1, 0.0], [0.0, 0.1], [0.0, 0.0], [0.0, 0.0]])
PERT = perturbations.bounded_disturbance(M, 0.5)
NOISY = sensors.gaussian()
SIGMA = np.eye(4) * 0.01**2


def test_paper_listing_4_runs_as_written():
    from cbfkit_mj.estimators import naive
    from cbfkit_mj.integration import forward_euler
    from cbfkit_mj.sensors import perfect
    from cbfkit_mj.simulation import simulator as sim2

    assert sim2 is simulator
    initial_state = jnp.array([2.0, 2.0, 0.0, -3 * jnp.pi / 4])
    x, u, z, p, dkeys, dvals = sim2.execute(
        x0=initial_state,
        dt=1e-2,
        num_steps=1000,
        dynamics=DYN,
        integrator=forward_euler,
        controller=CTRL,
        sensor=perfect,
        estimator=naive,
    )
    for a in (x, u, z, p, *dvals):
        assert isinstance(a, np.ndarray)
    assert x.shape == (1000, 4) and u.shape == (1000, 2) and z.shape == (1000, 4)
    assert p.shape == (1000, 4, 4)
    assert dkeys == ["distance"] and dvals[0].shape == (1000,)
    assert dvals[0][-1] < 0.25 < 5.0 < dvals[0][0]  # near the goal (the law circles it)


def test_step_convention_matches_hand_loop():
    """x[k] is the state after step k; u[k], z[k], data[k] are those used during step k."""
    x, u, z, p, dkeys, dvals = simulator.execute(
        X0, 0.01, 5, DYN, integration.forward_euler, CTRL, sensors.perfect, estimators.naive
    )
    xk = X0.astype(np.float32)
    for k in range(5):
        uk, data = CTRL(0.0, jnp.asarray(xk))
        f, g = DYN(jnp.asarray(xk))
        np.testing.assert_allclose(z[k], xk, rtol=1e-6)
        np.testing.assert_allclose(u[k], uk, rtol=1e-5)
        np.testing.assert_allclose(dvals[0][k], data["distance"], rtol=1e-6)
        xk = np.asarray(xk + 0.01 * (f + g @ uk))
        np.testing.assert_allclose(x[k], xk, rtol=1e-5, atol=1e-6)


def test_time_argument_is_k_dt():
    def ctrl(t, x):
        return jnp.zeros(1, x.dtype), {"t": t}

    dyn = lambda x: (jnp.zeros(1, x.dtype), jnp.ones((1, 1), x.dtype))
    *_, dkeys, dvals = simulator.execute(
        np.zeros(1),
        0.25,
        4,
        dyn,
        integration.forward_euler,
        ctrl,
        sensors.perfect,
        estimators.naive,
    )
    np.testing.assert_allclose(dvals[0], [0.0, 0.25, 0.5, 0.75])


def test_second_execute_does_not_recompile():
    traces = {"dyn": 0, "ctrl": 0}

    def dyn(x):
        traces["dyn"] += 1  # Python side effect: runs only while JAX traces
        return DYN(x)

    def ctrl(t, x):
        traces["ctrl"] += 1
        return CTRL(t, x)

    args = (dyn, integration.runge_kutta_4, ctrl, NOISY, estimators.naive)
    a = simulator.execute(
        X0, 0.01, 50, *args, perturbation=PERT, sigma=SIGMA, key=jax.random.PRNGKey(0)
    )
    after_first = dict(traces)
    assert after_first["dyn"] > 0
    before = simulator.cache_info()
    # new values of x0, dt, sigma and key: traced arguments, no new trace
    b = simulator.execute(
        X0 + 0.1, 0.02, 50, *args, perturbation=PERT, sigma=SIGMA * 2, key=jax.random.PRNGKey(1)
    )
    assert traces == after_first
    assert simulator.cache_info()["hits"] == before["hits"] + 1
    assert not np.allclose(a[0], b[0])
    # Monte Carlo: one trace for the first call, none for the second
    simulator.monte_carlo(np.tile(X0, (3, 1)), 0.01, 50, *args, perturbation=PERT, sigma=SIGMA)
    after_mc = dict(traces)
    simulator.monte_carlo(np.tile(X0, (3, 1)) + 1, 0.01, 50, *args, perturbation=PERT, sigma=SIGMA)
    assert traces == after_mc
    # a static argument (num_steps) does compile again
    simulator.execute(X0, 0.01, 51, *args, perturbation=PERT, sigma=SIGMA)
    assert traces["dyn"] > after_mc["dyn"]


def test_monte_carlo_equals_loop_of_execute_with_same_keys():
    b = 5
    rng = np.random.default_rng(0)
    x0s = X0 + 0.2 * rng.standard_normal((b, 4))
    keys = jax.random.split(jax.random.PRNGKey(42), b)
    args = (0.01, 80, DYN, integration.forward_euler, CTRL, NOISY, estimators.naive)
    kw = dict(perturbation=PERT, sigma=SIGMA)
    mc = simulator.monte_carlo(x0s, *args, keys=keys, chunk_size=2, **kw)  # 3 chunks, padded
    assert mc[0].shape == (b, 80, 4) and mc[1].shape == (b, 80, 2)
    assert mc[3].shape == (b, 80, 4, 4) and mc[5][0].shape == (b, 80)
    for i in range(b):
        one = simulator.execute(x0s[i], *args, key=keys[i], **kw)
        for got, want in zip(mc[:4], one[:4], strict=True):
            np.testing.assert_allclose(got[i], want, rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(mc[5][0][i], one[5][0], rtol=1e-5, atol=1e-5)
    # one key is split into B keys, like key=...
    one_key = simulator.monte_carlo(x0s, *args, keys=jax.random.PRNGKey(3), chunk_size=2, **kw)
    same = simulator.monte_carlo(x0s, *args, key=jax.random.PRNGKey(3), chunk_size=2, **kw)
    np.testing.assert_array_equal(one_key[0], same[0])


def test_same_key_same_result_and_keys_matter():
    args = (X0, 0.01, 80, DYN, integration.forward_euler, CTRL, NOISY, estimators.naive)
    kw = dict(perturbation=PERT, sigma=SIGMA)
    a = simulator.execute(*args, key=jax.random.PRNGKey(5), **kw)
    b = simulator.execute(*args, key=jax.random.PRNGKey(5), **kw)
    c = simulator.execute(*args, key=jax.random.PRNGKey(6), **kw)
    for x, y in zip(a[:4], b[:4], strict=True):
        np.testing.assert_array_equal(x, y)
    assert not np.allclose(a[0], c[0])
    # typed keys work too
    d = simulator.execute(*args, key=jax.random.key(5), **kw)
    assert np.all(np.isfinite(d[0]))


def test_diffusion_requires_a_stochastic_integrator():
    diff = lambda x: jnp.zeros((4, 2), x.dtype).at[0, 0].set(0.1).at[1, 1].set(0.1)
    x, *_ = simulator.execute(
        X0,
        0.01,
        20,
        DYN,
        integration.euler_maruyama,
        CTRL,
        sensors.perfect,
        estimators.naive,
        diffusion=diff,
    )
    assert np.all(np.isfinite(x))
    with pytest.raises(ValueError, match="euler_maruyama"):
        simulator.execute(
            X0,
            0.01,
            20,
            DYN,
            integration.forward_euler,
            CTRL,
            sensors.perfect,
            estimators.naive,
            diffusion=diff,
        )


def test_array_only_integrator_is_supported():
    """A CBFkit-style integrator that only handles arrays gets the derivative array."""
    calls = []

    def euler_arrays(x, xdot, dt):
        calls.append(type(xdot))
        return x + xdot * dt

    a = simulator.execute(X0, 0.01, 30, DYN, euler_arrays, CTRL, sensors.perfect, estimators.naive)
    b = simulator.execute(
        X0, 0.01, 30, DYN, integration.forward_euler, CTRL, sensors.perfect, estimators.naive
    )
    np.testing.assert_allclose(a[0], b[0], rtol=1e-6)


def test_progress_bar_runs():
    x, *_ = simulator.monte_carlo(
        np.tile(X0, (4, 1)),
        0.01,
        10,
        DYN,
        integration.forward_euler,
        CTRL,
        sensors.perfect,
        estimators.naive,
        chunk_size=2,
        progress=True,
    )
    assert x.shape == (4, 10, 4)


# ----------------------------------------------------------------------------- bad input

BASE = dict(
    dt=0.01,
    num_steps=10,
    dynamics=DYN,
    integrator=integration.forward_euler,
    controller=CTRL,
    sensor=sensors.perfect,
    estimator=estimators.naive,
)


@pytest.mark.parametrize(
    "change,match",
    [
        (dict(x0=np.zeros((2, 4))), r"x0 must have shape \(4,\) to match dynamics .*got \(2, 4\)"),
        (dict(x0=[1.0, np.nan, 0.0, 0.0]), r"x0 must be finite, got \[ 1\. nan"),
        (dict(x0=[1.0, np.inf, 0.0, 0.0]), r"x0 must be finite"),
        (dict(x0=["a", "b"]), r"x0 must be a numeric array"),
        (dict(dt=0.0), r"dt must be > 0, got 0\.0"),
        (dict(dt=-0.01), r"dt must be > 0, got -0\.01"),
        (dict(dt=float("nan")), r"dt must be > 0, got nan"),
        (dict(num_steps=0), r"num_steps must be an integer >= 1, got 0"),
        (dict(num_steps=-3), r"num_steps must be an integer >= 1, got -3"),
        (dict(num_steps=2.5), r"num_steps must be an integer >= 1, got 2\.5"),
        (dict(x0=np.zeros(3)), r"x0 must have shape \(4,\) to match dynamics .*got \(3,\)"),
        (dict(sigma=np.ones(3)), r"sigma must be a square"),
        (dict(c0=np.eye(3)), r"c0 must have shape \(4, 4\), got shape \(3, 3\)"),
        (dict(key=np.zeros(5)), r"key must be one key"),
        (dict(controller=lambda t, x: (jnp.zeros(3), {})), r"u of shape \(2,\), got.*\(3,\)"),
        (dict(controller=lambda t, x: (jnp.zeros(2), [1.0])), r"data a dict"),
        (dict(controller=lambda t, x: (jnp.zeros(2), {"s": "text"})), r"data"),
        (dict(dynamics=None), r"dynamics must be callable, got None"),
        (dict(perturbation=perturbations.bounded_disturbance(np.eye(3), 0.1)), r"M must have"),
    ],
)
def test_execute_bad_input(change, match):
    kw = dict(BASE, x0=X0)
    kw.update(change)
    with pytest.raises(ValueError, match=match):
        simulator.execute(**kw)


def test_varying_data_dict_is_an_error():
    calls = {"n": 0}

    def ctrl(t, x):
        calls["n"] += 1
        u, data = CTRL(t, x)
        if calls["n"] > 1:  # a different key set on a later call
            data = dict(data, extra=jnp.zeros(2))
        return u, data

    with pytest.raises(ValueError, match="same keys and leaf shapes at every call"):
        simulator.execute(
            X0, 0.01, 10, DYN, integration.forward_euler, ctrl, sensors.perfect, estimators.naive
        )


@pytest.mark.parametrize(
    "run,x0,match",
    [
        (
            "execute",
            np.zeros(3),
            r"^x0 must have shape \(4,\) to match dynamics \(f \(4,\), "
            r"g \(4, 2\)\), got \(3,\)$",
        ),
        ("execute", np.zeros(5), r"^x0 must have shape \(4,\) to match dynamics .*, got \(5,\)$"),
        (
            "execute",
            np.zeros((1, 4)),
            r"^x0 must have shape \(4,\) to match dynamics .*, "
            r"got \(1, 4\); for a batch of initial states use monte_carlo$",
        ),
        ("execute", np.zeros(()), r"^x0 must have shape \(4,\) .*, got \(\)$"),
        (
            "monte_carlo",
            np.zeros((2, 3)),
            r"^x0s must have shape \(B, 4\) to match dynamics "
            r"\(f \(4,\), g \(4, 2\)\), got \(2, 3\)$",
        ),
        (
            "monte_carlo",
            np.zeros(4),
            r"^x0s must have shape \(B, 4\) .*, got \(4,\); for one "
            r"initial state use execute",
        ),
        ("monte_carlo", np.zeros((2, 1, 4)), r"^x0s must have shape \(B, 4\) .*, got \(2, 1, 4\)$"),
    ],
)
def test_wrong_state_shape_names_the_argument_and_shapes(run, x0, match):
    traced = {"controller": 0}

    def ctrl(t, x):
        traced["controller"] += 1
        return CTRL(t, x)

    with pytest.raises(ValueError, match=match) as info:
        getattr(simulator, run)(x0, **dict(BASE, controller=ctrl))
    assert "*" not in str(info.value) and "dynamics(x) must return" not in str(info.value)
    assert traced["controller"] == 0  # raised before the closed loop is traced


def test_wrong_state_shape_of_a_model_that_cannot_tell_its_size():
    def strict(x):  # fails on any state but (2,)
        if x.shape != (2,):
            raise ValueError("needs two states")
        return x, jnp.eye(2)

    def ctrl(t, x):
        return jnp.zeros(2), {}

    kw = dict(BASE, dynamics=strict, controller=ctrl)
    with pytest.raises(
        ValueError,
        match=r"x0 must have shape \(n,\) \(one state vector\), "
        r"got \(1, 3\)",
    ):
        simulator.execute(np.zeros((1, 3)), **kw)
    with pytest.raises(
        ValueError,
        match=r"from x0 of shape \(3,\); does x0 have the model's "
        r"state size\? ValueError: needs two states",
    ):
        simulator.execute(np.zeros(3), **kw)
    with pytest.raises(
        ValueError,
        match=r"x0s must have shape \(B, n\) \(one row per trial\), "
        r"got \(3,\)",
    ):
        simulator.monte_carlo(np.zeros(3), **kw)


def test_monte_carlo_bad_input():
    kw = dict(BASE)
    with pytest.raises(ValueError, match=r"x0s must have shape \(B, 4\) .*got \(4,\)"):
        simulator.monte_carlo(X0, **kw)
    with pytest.raises(ValueError, match="x0s must be finite"):
        simulator.monte_carlo(np.full((2, 4), np.nan), **kw)
    with pytest.raises(ValueError, match=r"one key per trial \(3\), got 2"):
        simulator.monte_carlo(
            np.tile(X0, (3, 1)), keys=jax.random.split(jax.random.PRNGKey(0), 2), **kw
        )
    with pytest.raises(ValueError, match="chunk_size must be an integer >= 1, got 0"):
        simulator.monte_carlo(np.tile(X0, (3, 1)), chunk_size=0, **kw)
    with pytest.raises(ValueError, match="dt must be > 0"):
        simulator.monte_carlo(np.tile(X0, (3, 1)), **dict(kw, dt=-1.0))


def test_float64_when_enabled_locally():
    with jax.enable_x64(True):
        x, u, z, p, _, dvals = simulator.execute(
            X0, 0.01, 5, DYN, integration.forward_euler, CTRL, sensors.perfect, estimators.naive
        )
    assert x.dtype == np.float64 and u.dtype == np.float64 and p.dtype == np.float64
    x32, *_ = simulator.execute(
        X0, 0.01, 5, DYN, integration.forward_euler, CTRL, sensors.perfect, estimators.naive
    )
    assert x32.dtype == np.float32
    np.testing.assert_allclose(x, x32, rtol=1e-5)

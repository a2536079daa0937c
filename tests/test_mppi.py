"""MPPI (plain, CBF, STL) against closed forms: the warm start, the softmax weights, the Gaussian
posterior mean and the finite-horizon LQR optimum on a linear system, the STL robustness, and the
CBF-QP guarantee on the reach-avoid unicycle."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import cbfkit_mj.planners.mppi_planner as M
from cbfkit_mj import stl
from cbfkit_mj.certificates import (
    certificate_package,
    circle_obstacle,
    concatenate_certificates,
    linear_class_k,
    rectify_relative_degree,
    speed_limit,
)
from cbfkit_mj.integration import forward_euler
from cbfkit_mj.planners import mppi_costs as C
from cbfkit_mj.planners.mppi_loop import simulate_mppi
from cbfkit_mj.systems import double_integrator, dynamic_unicycle

KEY = jax.random.PRNGKey(0)


def _config(**kw):
    base = dict(
        num_samples=32,
        horizon=8,
        temperature=1.0,
        control_limits=(1.0,),
        dt=0.1,
        noise_std=(0.5,),
    )
    base.update(kw)
    return M.MPPIConfig(**base)


def _di_cost():
    return C.goal_tracking_cost(np.zeros(2), q=[1.0, 1.0], r=[0.1], q_final=[10.0, 10.0])


# ----------------------------------------------------------------------------- validation


@pytest.mark.parametrize(
    "field, value",
    [
        ("num_samples", 0),
        ("num_samples", 2.5),
        ("horizon", -1),
        ("temperature", 0.0),
        ("temperature", float("nan")),
        ("dt", -0.1),
        ("control_limits", (0.0,)),
        ("control_limits", (float("nan"),)),
        ("noise_std", (0.5, 0.5)),
        ("noise_std", (-1.0,)),
        ("control_cost", 1.5),
        ("iterations", 0),
    ],
)
def test_config_rejects_bad_fields(field, value):
    with pytest.raises(ValueError, match=field):
        _config(**{field: value})


def test_config_needs_exactly_one_noise():
    with pytest.raises(ValueError, match="noise_std"):
        _config(noise_cov=((0.25,),))
    with pytest.raises(ValueError, match="noise_cov"):
        _config(noise_std=None, noise_cov=((1.0, 0.0), (0.0, 1.0)))
    cfg = _config(noise_std=None, noise_cov=((0.25,),))
    np.testing.assert_allclose(cfg.covariance(), [[0.25]])


def test_bad_shapes_raise_and_nan_state_has_a_status():
    planner = M.mppi(_config(), double_integrator(dim=1), _di_cost())
    plan = planner.initial_plan
    with pytest.raises(ValueError, match="x must"):
        planner.step(plan, 0.0, jnp.zeros((2, 1)), KEY)
    with pytest.raises(ValueError, match="plan must"):
        planner.step(jnp.zeros((7, 1)), 0.0, jnp.zeros(2), KEY)
    with pytest.raises(ValueError, match="dynamics"):
        planner.step(plan, 0.0, jnp.zeros(3), KEY)
    with pytest.raises(ValueError, match="initial_plan"):
        M.mppi(_config(), double_integrator(dim=1), _di_cost(), initial_plan=2 * jnp.ones((8, 1)))
    with pytest.raises(ValueError, match="x0"):
        simulate_mppi(planner, jnp.array([jnp.nan, 0.0]), KEY, 10, 0.1)
    with pytest.raises(ValueError, match="whole multiple"):
        simulate_mppi(planner, jnp.zeros(2), KEY, 10, 0.03)

    u, new_plan, data = jax.jit(planner.step)(plan, 0.0, jnp.array([jnp.nan, 0.0]), KEY)
    assert int(data["status"]) == M.INVALID_STATE
    assert np.all(np.isfinite(u)) and np.all(np.isfinite(new_plan))

    def nan_cost(t0, xs, us):
        return jnp.nan * jnp.sum(xs)

    bad = M.mppi(_config(), double_integrator(dim=1), nan_cost)
    u, new_plan, data = jax.jit(bad.step)(0.3 * jnp.ones((8, 1)), 0.0, jnp.array([1.0, 0.0]), KEY)
    assert int(data["status"]) == M.NO_FINITE_SAMPLE
    np.testing.assert_allclose(u, [0.3])
    np.testing.assert_allclose(new_plan, 0.3 * np.ones((8, 1)))


# ----------------------------------------------------------------------------- closed forms


def test_zero_noise_single_sample_returns_the_warm_start():
    cfg = _config(num_samples=1, noise_std=(0.0,))
    planner = M.mppi(cfg, double_integrator(dim=1), _di_cost())
    plan = jnp.linspace(-0.8, 0.8, 8)[:, None]
    u, new_plan, data = jax.jit(planner.step)(plan, 0.0, jnp.array([1.0, -0.5]), KEY)
    np.testing.assert_allclose(u, plan[0], rtol=0, atol=1e-7)
    np.testing.assert_allclose(new_plan, jnp.concatenate([plan[1:], plan[-1:]]), atol=1e-7)
    assert int(data["status"]) == M.OK


@pytest.mark.parametrize("control_cost", [0.0, 1.0])
def test_weights_are_the_softmax_of_the_costs(control_cost):
    dyn = double_integrator(dim=1)
    cfg = _config(num_samples=64, temperature=0.7, control_cost=control_cost)
    cost = _di_cost()
    planner = M.mppi(cfg, dyn, cost, return_samples=True)
    plan = 0.2 * jnp.ones((8, 1))
    x = jnp.array([1.0, 0.3])
    u, _, data = jax.jit(planner.step)(plan, 0.0, x, KEY)
    v = np.asarray(data["samples"])
    assert v.shape == (64, 8, 1) and np.all(np.abs(v) <= 1.0)
    xs = jax.vmap(lambda vi: M.rollout(dyn, x, vi, cfg.dt, forward_euler))(jnp.asarray(v))
    costs = np.asarray(jax.vmap(lambda a, b: cost(0.0, a, b))(xs, jnp.asarray(v)), float)
    costs = costs + control_cost * cfg.temperature * np.sum(
        np.asarray(plan) / 0.25 * (v - np.asarray(plan)), axis=(1, 2)
    )
    costs = np.asarray(costs)
    np.testing.assert_allclose(data["costs"], costs, rtol=1e-4, atol=1e-4)
    z = -(costs - costs.min()) / cfg.temperature
    w = np.exp(z) / np.exp(z).sum()
    np.testing.assert_allclose(data["weights"], w, rtol=1e-3, atol=1e-6)
    np.testing.assert_allclose(u, np.einsum("k,khm->hm", w, v)[0], rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(data["ess"], 1.0 / np.sum(w**2), rtol=1e-3)


def test_weights_ignore_non_finite_costs():
    w = M.mppi_weights(jnp.array([1.0, jnp.nan, jnp.inf, 2.0]), 1.0)
    e = np.exp([0.0, -1.0])
    np.testing.assert_allclose(w, [e[0] / e.sum(), 0, 0, e[1] / e.sum()], rtol=1e-6)


def _quadratic_form(cost, dyn, x0, h, dt):
    """``J(U) = 1/2 U' A U + b' U + c`` of the quadratic trajectory cost over the flat plan."""

    def j(flat):
        xs = M.rollout(dyn, x0, flat.reshape(h, 1), dt, forward_euler)
        return cost(0.0, xs, flat.reshape(h, 1))

    z = jnp.zeros(h)
    return np.asarray(jax.hessian(j)(z), float), np.asarray(jax.grad(j)(z), float)


def _riccati_first_input(x0, dt, h, q, r, qf):
    a = np.array([[1.0, dt], [0.0, 1.0]])
    b = np.array([[0.0], [dt]])
    p = qf
    for _ in range(h):
        k = np.linalg.solve(r + b.T @ p @ b, b.T @ p @ a)
        p = q + a.T @ p @ (a - b @ k)
    return float(-(k @ x0)[0])


def test_linear_quadratic_mppi_matches_the_posterior_mean_and_lqr():
    dyn = double_integrator(dim=1)
    h, dt = 8, 0.1
    x0 = jnp.array([1.0, 0.5])
    cost = _di_cost()
    amat, bvec = _quadratic_form(cost, dyn, x0, h, dt)
    lqr_plan = -np.linalg.solve(amat, bvec)
    u_lqr = _riccati_first_input(
        np.asarray(x0), dt, h, np.eye(2), np.array([[0.1]]), 10 * np.eye(2)
    )
    assert abs(lqr_plan[0] - u_lqr) < 1e-3  # the cost is the finite-horizon LQR cost

    # one update from U = 0: the mean of N(0, Sigma) exp(-J / lambda), in closed form
    lam, sd = 2.0, 1.0
    posterior = -np.linalg.solve(lam / sd**2 * np.eye(h) + amat, bvec)
    errors = []
    for k in (64, 16384):
        cfg = _config(
            num_samples=k, horizon=h, temperature=lam, noise_std=(sd,), control_limits=(np.inf,)
        )
        u, _, _ = jax.jit(M.mppi(cfg, dyn, cost).step)(jnp.zeros((h, 1)), 0.0, x0, KEY)
        errors.append(abs(float(u[0]) - posterior[0]))
    assert errors[1] < 0.02 * abs(posterior[0]) + 0.01
    assert errors[1] < errors[0]

    # repeated updates without the input term converge to the unconstrained optimum (LQR)
    errors = []
    for k in (64, 4096):
        cfg = _config(
            num_samples=k,
            horizon=h,
            temperature=0.5,
            noise_std=(1.5,),
            control_limits=(np.inf,),
            control_cost=0.0,
            iterations=25,
        )
        u, _, _ = jax.jit(M.mppi(cfg, dyn, cost).step)(jnp.zeros((h, 1)), 0.0, x0, KEY)
        errors.append(abs(float(u[0]) - u_lqr))
    assert errors[1] < 0.03 * abs(u_lqr) + 0.02
    assert errors[1] < errors[0]


def test_same_key_same_result():
    planner = M.mppi(_config(), double_integrator(dim=1), _di_cost())
    step = jax.jit(planner.step)
    x = jnp.array([1.0, 0.0])
    a = step(planner.initial_plan, 0.0, x, KEY)
    b = step(planner.initial_plan, 0.0, x, KEY)
    c = step(planner.initial_plan, 0.0, x, jax.random.PRNGKey(1))
    np.testing.assert_array_equal(a[1], b[1])
    assert not np.array_equal(np.asarray(a[1]), np.asarray(c[1]))
    u, data = planner.controller(0.0, x, KEY)
    np.testing.assert_allclose(u, a[0], rtol=1e-6)


def test_simulate_threads_the_plan_like_a_loop_of_steps():
    dyn = double_integrator(dim=1)
    planner = M.mppi(_config(num_samples=16), dyn, _di_cost())
    x0 = jnp.array([1.0, 0.0])
    traj = jax.jit(lambda x, k: simulate_mppi(planner, x, k, 12, 0.1))(x0, KEY)
    step = jax.jit(planner.step)
    x, plan = x0, planner.initial_plan
    for j in range(12):
        u, plan, _ = step(plan, j * 0.1, x, jax.random.fold_in(KEY, j))
        f, g = dyn(x)
        x = x + 0.1 * (f + g @ u)
        np.testing.assert_allclose(traj.x[j], x, rtol=1e-5, atol=1e-6)
    assert traj.plan_data["status"].shape == (12,)


# ----------------------------------------------------------------------------- STL


def test_stl_cost_is_the_negated_robustness_of_the_rollout():
    dyn = dynamic_unicycle()
    phi = stl.And(
        (
            stl.Eventually(stl.Predicate("dist", "<=", 1.0), (0.0, 0.6)),
            stl.Always(stl.Predicate("speed", "<=", 0.8)),
        )
    )

    def signals(xs, us):
        return {"dist": jnp.hypot(xs[:, 0] - 1.0, xs[:, 1]), "speed": jnp.abs(xs[:, 2])}

    cfg = M.MPPIConfig(16, 10, 0.5, (1.0, 2.0), 0.1, noise_std=(0.5, 0.5), control_cost=0.0)
    planner = M.mppi_stl(cfg, dyn, None, phi, signals, weight=2.0, return_samples=True)
    x = jnp.array([0.0, 0.0, 0.5, 0.0])
    _, _, data = jax.jit(planner.step)(planner.initial_plan, 0.0, x, KEY)
    for i in range(4):
        vi = data["samples"][i]
        xs = M.rollout(dyn, x, vi, cfg.dt)
        np.testing.assert_allclose(data["rollouts"][i], xs, rtol=1e-6)
        rho = stl.robustness(phi, signals(xs, vi), cfg.dt)[0]
        np.testing.assert_allclose(data["costs"][i], -2.0 * rho, rtol=1e-5, atol=1e-6)
    with pytest.raises(ValueError, match="signals must return"):
        C.stl_cost(phi, lambda xs, us: {"dist": xs[:, 0]}, 0.1)(0.0, jnp.zeros((3, 4)), None)


# ----------------------------------------------------------------------------- CBF


def test_barrier_cost_closed_form():
    h = circle_obstacle([0.0, 0.0], 1.0)
    cost = C.barrier_cost(h, 0.1, gamma=0.5, violation_weight=3.0, condition_weight=2.0)
    xs = jnp.array([[2.0, 0.0], [1.2, 0.0], [0.5, 0.0]])  # h = 3, 0.44, -0.75
    expected = 3.0 * 0.75 + 2.0 * ((1.5 - 0.44) + (0.22 + 0.75))
    np.testing.assert_allclose(cost(0.0, xs, None), expected, rtol=1e-5)
    with pytest.raises(ValueError, match="gamma"):
        C.barrier_cost(h, 0.1, gamma=0.0)


def test_mppi_cbf_keeps_the_unicycle_safe_where_plain_mppi_does_not():
    dyn, qp_barriers, _ = _reach_avoid()
    cfg = M.MPPIConfig(32, 15, 1.0, (1.0, np.pi), 0.05, noise_std=(0.5, 0.3), control_cost=0.0)
    goal = jnp.array([-2.0, -2.0, 0.0, 0.0])
    cost = C.goal_tracking_cost(goal, q=[1, 1, 0, 0], r=[0.01, 0.01], q_final=[10, 10, 0, 0])
    x0 = jnp.array([2.0, 2.0, 0.0, -3 * jnp.pi / 4])
    # no barrier in the cost: only the CBF-QP filter stands between the plan and the obstacle
    safe = M.mppi_cbf(
        cfg,
        dyn,
        cost,
        circle_obstacle([0.9, 1.0], 0.5),
        qp_barriers=qp_barriers,
        violation_weight=0.0,
        condition_weight=0.0,
        p_mat=jnp.diag(jnp.array([1.0, 0.1])),
    )
    plain = M.mppi(cfg, dyn, cost)

    def h_obs(x):
        return (x[:, 0] - 0.9) ** 2 + (x[:, 1] - 1.0) ** 2 - 0.25

    for planner, is_safe in ((safe, True), (plain, False)):
        traj = jax.jit(lambda x, k, p=planner: simulate_mppi(p, x, k, 300, 0.01))(x0, KEY)
        x = np.asarray(traj.x)
        assert np.all(np.isfinite(x))
        if is_safe:
            assert h_obs(x).min() >= 0.0
            assert np.abs(x[:, 2]).max() <= 1.0
            assert np.all(np.asarray(traj.filter_data["qp_status"]) == 0)
            assert np.any(np.abs(np.asarray(traj.u - traj.u_mppi)) > 1e-3)  # the filter acted
        else:
            assert h_obs(x).min() < 0.0


# ------------------------------------------------------- time to reach, filtered rollouts


def _reach_avoid():
    """The paper's reach-avoid unicycle: dynamics, Listing 3's QP barriers (rectified obstacle
    with alpha 10, speed limit with alpha 1) and the speed barrier alone."""
    dyn = dynamic_unicycle()
    obstacle = rectify_relative_degree(circle_obstacle([0.9, 1.0], 0.5), dyn, 4, roots=-jnp.ones(2))
    speed = certificate_package(speed_limit, n=4)
    speed_only = speed(certificate_conditions=linear_class_k(1.0), v_max=1.0)
    qp_barriers = concatenate_certificates(
        obstacle(certificate_conditions=linear_class_k(10.0)), speed_only
    )
    return dyn, qp_barriers, speed_only


def test_first_passage_cost_closed_form():
    cost = C.first_passage_cost(
        lambda x: jnp.abs(x[0]),
        0.1,
        distance_weight=2.0,
        time_weight=1.0,
        terminal_weight=10.0,
        r=[0.1],
        hold_weight=0.5,
    )
    us = jnp.array([[1.0], [2.0], [0.0], [1.0], [0.0]])
    # arrives at k* = 3 (d = 0.05 <= 0.1): 3 steps of 2 d + 1, then 0.5 d, no terminal term
    xs = jnp.array([[3.0], [2.0], [1.0], [0.05], [1.0], [2.0]])
    expected = (7.0 + 5.0 + 3.0) + 0.5 * (0.05 + 1.0) + 0.1 * 6.0
    np.testing.assert_allclose(cost(0.0, xs, us), expected, rtol=1e-6)
    # never arrives: every step and the terminal distance are charged
    far = jnp.array([[3.0], [2.0], [1.0], [0.5], [0.4], [0.3]])
    expected = 7.0 + 5.0 + 3.0 + 2.0 + 1.8 + 10.0 * 0.3 + 0.1 * 6.0
    np.testing.assert_allclose(cost(0.0, far, us), expected, rtol=1e-6)
    # passing through the goal fast costs less than stopping short of it
    plain = C.first_passage_cost(lambda x: jnp.abs(x[0]), 0.1, terminal_weight=10.0)
    through = jnp.array([[1.0], [0.5], [0.0], [-0.5], [-1.0], [-1.5]])
    short = jnp.array([[1.0], [0.6], [0.35], [0.2], [0.15], [0.15]])
    assert plain(0.0, through, us) < plain(0.0, short, us)
    with pytest.raises(ValueError, match="goal_radius"):
        C.first_passage_cost(lambda x: x[0], 0.0)
    with pytest.raises(ValueError, match="hold_weight"):
        C.first_passage_cost(lambda x: x[0], 0.1, hold_weight=-1.0)


def test_cbf_projection_filter_equals_the_qp_with_one_active_row():
    dyn, qp_barriers, speed_only = _reach_avoid()
    p_mat = jnp.diag(jnp.array([1.0, 0.1]))
    proj = C.cbf_projection_filter((1.0, np.pi), dyn, speed_only, p_mat=p_mat)
    qp = C.cbf_qp_filter((1.0, np.pi), dyn, speed_only, p_mat=p_mat)
    x = jnp.array([0.0, 0.0, 0.8, 0.3])
    # speed row: -2 v a + (1 - v^2) >= 0, i.e. a <= (1 - v^2) / (2 v) = 0.225; omega untouched
    u = proj(0.0, x, jnp.array([1.0, 0.3]))
    np.testing.assert_allclose(u, [0.36 / 1.6, 0.3], rtol=1e-5)
    np.testing.assert_allclose(u, qp(0.0, x, jnp.array([1.0, 0.3]))[0], atol=1e-4)
    # satisfied rows leave the input alone (only the box clip applies)
    np.testing.assert_allclose(proj(0.0, x, jnp.array([-0.5, 4.0])), [-0.5, np.pi], rtol=1e-6)
    # the obstacle row couples a and omega: its projection is in the P norm, as the QP's
    both_proj = C.cbf_projection_filter((1.0, np.pi), dyn, qp_barriers, p_mat=p_mat)
    both_qp = C.cbf_qp_filter((1.0, np.pi), dyn, qp_barriers, p_mat=p_mat)
    x = jnp.array([1.8, 1.7, 0.5, -2.3])  # heading for the disc, the speed row inactive
    u_nom = jnp.array([0.2, 0.0])
    u_qp, data = both_qp(0.0, x, u_nom)
    assert int(data["qp_status"]) == 0
    assert np.abs(np.asarray(u_qp - u_nom)).max() > 1e-2  # the obstacle row is active
    assert np.all(np.abs(np.asarray(u_qp)) < np.array([1.0, np.pi]))
    np.testing.assert_allclose(both_proj(0.0, x, u_nom), u_qp, atol=1e-4)
    with pytest.raises(ValueError, match="CertificateCollection"):
        C.cbf_projection_filter((1.0, np.pi), dyn, circle_obstacle([0.9, 1.0], 0.5))


def test_rollout_input_filter_maps_every_input_at_its_time():
    dyn = double_integrator(dim=1)
    us = jnp.zeros((4, 1))
    dt, t0 = 0.1, 2.0
    xs = M.rollout(dyn, jnp.zeros(2), us, dt, input_filter=lambda t, x, u: u + t, t0=t0)
    ref = M.rollout(dyn, jnp.zeros(2), t0 + dt * jnp.arange(4.0)[:, None], dt)
    np.testing.assert_allclose(xs, ref, rtol=1e-6)
    with pytest.raises(ValueError, match="rollout_filter"):
        M.mppi(_config(), dyn, _di_cost(), rollout_filter=3)


def test_filtered_rollouts_respect_the_speed_limit():
    dyn, qp_barriers, _ = _reach_avoid()
    cfg = M.MPPIConfig(64, 30, 0.5, (1.0, np.pi), 0.05, noise_std=(0.5, 0.3), control_cost=0.0)
    cost = C.first_passage_cost(lambda x: jnp.linalg.norm(x[:2] - jnp.array([-2.0, -2.0])), 0.08)
    plan0 = jnp.tile(jnp.array([1.0, 0.0]), (30, 1))
    x = jnp.array([2.0, 2.0, 0.9, -3 * jnp.pi / 4])
    speeds = {}
    for flag in (False, True):
        planner = M.mppi_cbf(
            cfg,
            dyn,
            cost,
            circle_obstacle([0.9, 1.0], 0.5),
            qp_barriers=qp_barriers,
            filter_rollouts=flag,
            initial_plan=plan0,
            return_samples=True,
        )
        _, _, data = planner.plan(plan0, 0.0, x, KEY)
        speeds[flag] = float(np.abs(np.asarray(data["rollouts"])[..., 2]).max())
    assert speeds[False] > 1.5  # full throttle for 1.5 s past the limit
    assert speeds[True] <= 1.0
    with pytest.raises(ValueError, match="not both"):
        M.mppi_cbf(
            cfg,
            dyn,
            cost,
            circle_obstacle([0.9, 1.0], 0.5),
            qp_barriers=qp_barriers,
            filter_rollouts=True,
            rollout_filter=lambda t, x, u: u,
        )


def test_mppi_cbf_reaches_the_goal_before_the_cbf_clf_qp():
    """The reach-avoid unicycle (Listing 3's barriers and limits): MPPI-CBF with the
    time-to-reach cost and filtered rollouts (the benchmark's design, 256 samples) comes within
    0.1 m of the goal in fewer steps than the paper's CBF-CLF-QP, no barrier below 0."""
    from cbfkit_mj import simulator
    from cbfkit_mj.controllers import vanilla_cbf_clf_qp_controller
    from cbfkit_mj.estimators import naive
    from cbfkit_mj.sensors import perfect
    from cbfkit_mj.systems.unicycle import dynamic_goal_controller

    dyn, qp_barriers, _ = _reach_avoid()
    p_mat = jnp.diag(jnp.array([1.0, 0.1]))
    x0 = jnp.array([2.0, 2.0, 0.0, -3 * jnp.pi / 4])
    goal = jnp.array([-2.0, -2.0])

    def steps_to_goal(x):
        d = np.hypot(x[:, 0] - goal[0], x[:, 1] - goal[1])
        return int(np.argmax(d <= 0.1)) + 1 if (d <= 0.1).any() else None

    def h_obs(x):
        return (x[:, 0] - 0.9) ** 2 + (x[:, 1] - 1.0) ** 2 - 0.25

    qp = vanilla_cbf_clf_qp_controller(
        jnp.array([1.0, np.pi]),
        dynamic_goal_controller(1.0, -2.0, -2.0),
        dyn,
        qp_barriers,
        p_mat=p_mat,
    )
    x_qp = np.asarray(simulator.execute(x0, 0.01, 800, dyn, forward_euler, qp, perfect, naive)[0])
    base = steps_to_goal(x_qp)
    assert base is not None

    cfg = M.MPPIConfig(256, 30, 0.5, (1.0, np.pi), 0.05, noise_std=(0.5, 0.3), control_cost=0.0)
    cost = C.first_passage_cost(
        lambda x: jnp.linalg.norm(x[:2] - goal),
        0.08,
        distance_weight=5.0,
        time_weight=1.0,
        terminal_weight=25.0,
        r=[0.01, 0.01],
        hold_weight=0.5,
    )
    planner = M.mppi_cbf(
        cfg,
        dyn,
        cost,
        circle_obstacle([0.9, 1.0], 0.5),
        qp_barriers=qp_barriers,
        gamma=0.5,
        p_mat=p_mat,
        filter_rollouts=True,
        initial_plan=jnp.tile(jnp.array([1.0, 0.0]), (30, 1)),
    )
    traj = jax.jit(lambda k: simulate_mppi(planner, x0, k, base, 0.01))(KEY)
    x = np.asarray(traj.x)
    steps = steps_to_goal(x)
    assert steps is not None and steps < base - 10
    assert h_obs(x).min() >= 0.0
    assert np.abs(x[:, 2]).max() <= 1.0
    assert np.all(np.asarray(traj.filter_data["qp_status"]) == 0)

"""The HSR closed loop: future-focused and corridor CBFs, the human estimator, the CBF-QP, the
three backends and the Monte Carlo reduction."""

from __future__ import annotations

import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cbfkit_mj.certificates.future_focused import (
    closest_approach,
    future_focused,
    relative_motion,
)
from cbfkit_mj.hsr import commands as HCMD
from cbfkit_mj.hsr import constants as C
from cbfkit_mj.hsr import controller as HC
from cbfkit_mj.hsr import tracking as HT
from cbfkit_mj.hsr.barriers import corridor_hr
from cbfkit_mj.hsr.closed_loop import segment_length, simulate, trial_init, trial_keys
from cbfkit_mj.hsr.montecarlo import run_monte_carlo
from cbfkit_mj.hsr.results import METRIC_NAMES, explain_infeasible, summarize
from cbfkit_mj.hsr.scenario import Scenario, replace

# A short, dense version of the default scenario: the human crosses the robot's path between
# 3 s and 6 s, the trial ends at 16 s (the goal is 2.2 m ahead: 10.5 s without the human).
SHORT = replace(
    Scenario(),
    simulation={"duration": 16.0},
    goal={"position": [2.2, 0.0]},
    human={"crossing_time": [3.0, 6.0], "speed": [0.3, 0.6]},
    montecarlo={"chunk_size": 8, "keep_worst": 2, "keep_sample": 2},
)

# --- future-focused CBF ------------------------------------------------------------------------


def _random_states(rng: np.random.Generator, n: int) -> np.ndarray:
    scale = np.array([2.0, 2.0, 0.3, 3.0, 2.0, 2.0, 0.8, 0.8])
    return rng.normal(size=(n, 8)) * scale


def single(rec):
    """A one-robot, one-person :class:`StepRecord` ``(B, T, ...)`` without its agent axes."""
    return rec._replace(
        robot=rec.robot[:, :, 0],
        human=rec.human[:, :, 0],
        human_est=rec.human_est[:, :, 0, 0],
        measurement=rec.measurement[:, :, 0, 0],
        u=rec.u[:, :, 0],
        u_nom=rec.u_nom[:, :, 0],
        h=rec.h[:, :, 0],
        status=rec.status[:, :, 0],
        slack=rec.slack[:, :, 0],
        distance=rec.distance[:, :, 0, 0],
        contact=rec.contact[:, :, 0, 0],
    )


def test_future_focused_is_the_minimum_over_the_horizon():
    rng = np.random.default_rng(0)
    T, R, d = 2.5, 0.6, 0.11
    taus = np.linspace(0.0, T, 20001)
    xs = _random_states(rng, 300)
    with jax.enable_x64(True):
        h = jax.jit(jax.vmap(future_focused(T, R, offset=d), in_axes=(None, 0)))
        rel = jax.jit(jax.vmap(lambda x: relative_motion(x, d)))
        closest = jax.jit(jax.vmap(lambda x: closest_approach(x, T, d)))
        hv = np.asarray(h(0.0, xs))
        r0s, ws = (np.asarray(a) for a in rel(xs))
        tau, _ = (np.asarray(a) for a in closest(xs))
    for i in range(xs.shape[0]):
        d2 = np.sum((r0s[i][None] + taus[:, None] * ws[i][None]) ** 2, axis=1)
        assert hv[i] == pytest.approx(d2.min() - R * R, abs=1e-6)
        assert abs(tau[i] - taus[np.argmin(d2)]) < 2e-3 or np.ptp(d2) < 1e-9


def test_future_focused_gradient_matches_finite_differences():
    rng = np.random.default_rng(1)
    xs = _random_states(rng, 200)
    eye = np.eye(8)
    with jax.enable_x64(True):
        h = future_focused(3.0, 0.55, offset=0.11)
        grad = np.asarray(jax.jit(jax.vmap(jax.grad(h, argnums=1), in_axes=(None, 0)))(0.0, xs))
        hv = jax.jit(jax.vmap(h, in_axes=(None, 0)))
        fd = np.stack(
            [
                (np.asarray(hv(0.0, xs + 1e-6 * e)) - np.asarray(hv(0.0, xs - 1e-6 * e))) / 2e-6
                for e in eye
            ],
            axis=1,
        )
    np.testing.assert_allclose(grad, fd, rtol=1e-5, atol=1e-6)


def test_future_focused_cases_and_c1_at_the_switches():
    T, R = 2.0, 0.5
    with jax.enable_x64(True):
        h = jax.jit(future_focused(T, R))
        grad = jax.jit(jax.grad(future_focused(T, R), argnums=1))
        # moving apart: the current distance counts
        x = jnp.array([0.0, 0.0, 0.2, np.pi, 1.0, 0.0, 0.1, 0.0])
        assert float(h(0.0, x)) == pytest.approx(1.0 - R * R)
        # head-on within the horizon: predicted collision, h = -R^2
        x = jnp.array([0.0, 0.0, 0.2, 0.0, 1.0, 0.0, -0.3, 0.0])
        assert float(h(0.0, x)) == pytest.approx(-R * R)
        # closest point beyond the horizon: the distance at T
        x = jnp.array([0.0, 0.0, 0.1, 0.0, 5.0, 0.0, 0.0, 0.0])
        assert float(h(0.0, x)) == pytest.approx((5.0 - 0.2) ** 2 - R * R)
        # zero relative velocity: constant distance
        x = jnp.array([0.0, 0.0, 0.2, 0.0, 0.0, 1.0, 0.2, 0.0])
        assert float(h(0.0, x)) == pytest.approx(1.0 - R * R)
        # value and gradient continuous where tau* leaves [0, T]: robot at rest at the origin,
        # agent at (1, 0.5) (r0 = (-1, -0.5), w = -v_h)
        at_zero = np.array([0.0, 0.0, 0.0, 0.0, 1.0, 0.5, -0.1, 0.2])  # r0 . w = 0
        at_end = np.array([0.0, 0.0, 0.0, 0.0, 1.0, 0.5, -1.0 / T, -0.5 / T])  # -r0.w = T|w|^2
        for base in (at_zero, at_end):
            r0, w = (np.asarray(a) for a in relative_motion(jnp.asarray(base)))
            assert min(abs(r0 @ w), abs(-(r0 @ w) - T * (w @ w))) < 1e-12
            for e in np.eye(8)[4:]:
                lo, hi = base - 1e-7 * e, base + 1e-7 * e
                assert float(h(0.0, lo)) == pytest.approx(float(h(0.0, hi)), abs=1e-6)
                np.testing.assert_allclose(grad(0.0, lo), grad(0.0, hi), atol=1e-5)


def test_future_focused_offset_moves_the_predicted_point():
    with jax.enable_x64(True):
        h0 = future_focused(1.0, 0.5, offset=0.0)
        hd = future_focused(1.0, 0.5, offset=0.11)
        x = jnp.array([0.0, 0.0, 0.0, np.pi / 2, 0.0, 1.0, 0.0, 0.0])  # agent straight ahead
        assert float(h0(0.0, x)) == pytest.approx(1.0 - 0.25)
        assert float(hd(0.0, x)) == pytest.approx(0.89**2 - 0.25)


def test_corridor_barriers_closed_form():
    xmin, xmax, ymin, ymax, m, d = -1.0, 6.0, -1.0, 1.0, 0.235, 0.11
    hs = corridor_hr(xmin, xmax, ymin, ymax, margin=m, offset=d)
    x = jnp.array([1.0, 0.3, 0.2, 0.4, 0.0, 0.0, 0.0, 0.0])
    cx, cy = 1.0 + d * np.cos(0.4), 0.3 + d * np.sin(0.4)
    vx, vy = 0.2 * np.cos(0.4), 0.2 * np.sin(0.4)
    want = [vx + cx - (xmin + m), (xmax - m) - cx - vx, vy + cy - (ymin + m), (ymax - m) - cy - vy]
    np.testing.assert_allclose([float(h(0.0, x)) for h in hs], want, rtol=1e-6)
    with pytest.raises(ValueError, match="ymax - ymin"):
        corridor_hr(0, 5, 0, 0.4, margin=0.215)
    with pytest.raises(ValueError, match="horizon"):
        future_focused(0.0, 0.5)


# --- human estimation --------------------------------------------------------------------------


def test_kalman_filter_matches_the_textbook_equations():
    dt, s, q, sv = 0.02, 0.03, 0.05, 0.5
    rng = np.random.default_rng(2)
    ys = np.cumsum(rng.normal(size=(50, 2)) * 0.02, axis=0)
    with jax.enable_x64(True):
        est = HT.constant_velocity_kalman(dt, s, q, sv)
        z, c = est.init(jnp.asarray(ys[0]))
        F = np.kron(np.array([[1, dt], [0, 1]]), np.eye(2))
        Q = q * np.kron(np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]]), np.eye(2))
        H = np.hstack([np.eye(2), np.zeros((2, 2))])
        zr, Pr = np.r_[ys[0], 0.0, 0.0], np.diag([s**2, s**2, sv**2, sv**2])
        step = jax.jit(est.step)
        for y in ys[1:]:
            z, c = step(0.0, jnp.asarray(y), z, None, c)
            zp, Pp = F @ zr, F @ Pr @ F.T + Q
            K = Pp @ H.T @ np.linalg.inv(H @ Pp @ H.T + s**2 * np.eye(2))
            zr, Pr = zp + K @ (y - H @ zp), (np.eye(4) - K @ H) @ Pp
            np.testing.assert_allclose(z, zr, atol=1e-10)
            np.testing.assert_allclose(c, Pr, atol=1e-10)


def test_kalman_filter_recovers_a_constant_velocity():
    est = HT.constant_velocity_kalman(0.02, 0.03, 0.02, 0.5)
    sensor = HT.human_sensor(0.03)
    v = jnp.array([0.4, -0.3])
    key = jax.random.key(0)

    def body(carry, k):
        z, c = carry
        t = k * 0.02
        y = sensor(t, jnp.array([1.0, 2.0]) + v * t, None, jax.random.fold_in(key, k))
        z, c = est.step(t, y, z, None, c)
        return (z, c), z

    z0, c0 = est.init(jnp.array([1.0, 2.0]))
    _, zs = jax.jit(lambda: jax.lax.scan(body, (z0, c0), jnp.arange(1, 1500)))()
    vel = np.asarray(zs[500:, 2:])
    np.testing.assert_allclose(vel.mean(axis=0), v, atol=0.01)
    assert vel.std(axis=0).max() < 0.06  # the filter smooths the 3 cm noise to a few cm/s


def test_scheduled_kalman_matches_the_covariance_filter():
    dt, s, q, sv = 0.01, 0.03, 0.02, 0.5
    rng = np.random.default_rng(4)
    ys = np.cumsum(rng.normal(size=(400, 2)) * 0.01, axis=0)
    with jax.enable_x64(True):
        est = HT.constant_velocity_kalman(dt, s, q, sv)
        sched = HT.kalman_schedule(dt, s, q, sv, 300)  # beyond 300 updates: the last gain
        step = jax.jit(est.step)
        update = jax.jit(lambda k, y, z: HT.scheduled_kalman_update(sched, k, y, z))
        z, c = est.init(jnp.asarray(ys[0]))
        z2 = z
        for k in range(1, ys.shape[0]):
            z, c = step(0.0, jnp.asarray(ys[k]), z, None, c)
            z2 = update(jnp.asarray(k), jnp.asarray(ys[k]), z2)
            np.testing.assert_allclose(z2, z, atol=1e-9)
    # the gains converge to the steady-state Kalman gain of one axis (discrete Riccati equation)
    from scipy.linalg import solve_discrete_are

    F = np.array([[1.0, dt], [0.0, 1.0]])
    Q = q * np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]])
    P = solve_discrete_are(F.T, np.array([[1.0], [0.0]]), Q, np.array([[s**2]]))
    steady = P[:, 0] / (P[0, 0] + s**2)
    np.testing.assert_allclose(HT.kalman_schedule(dt, s, q, sv, 3000).gains[-1], steady, rtol=1e-6)


def test_speed_command_integrates_the_acceleration_within_a_band():
    dt, v_max = 0.01, 0.222
    # the target integrates a from the last target, not from the measured speed
    assert float(HCMD.speed_command(0.10, 0.095, 0.5, dt, v_max)) == pytest.approx(0.105)
    # held within the band of the measured speed (a blocked base does not wind up) ...
    band = C.SPEED_COMMAND_BAND
    assert float(HCMD.speed_command(0.20, 0.0, 0.5, dt, v_max)) == pytest.approx(band)
    assert float(HCMD.speed_command(-0.2, 0.0, -0.5, dt, v_max)) == pytest.approx(-band)
    # ... and within the top speed
    assert float(HCMD.speed_command(0.221, 0.221, 0.5, dt, v_max)) == pytest.approx(v_max)
    assert float(HCMD.speed_command(-0.221, -0.221, -0.5, dt, v_max)) == pytest.approx(-v_max)


def test_mujoco_base_realises_the_commanded_acceleration():
    """Through speed_command the wheeled base follows the dynamic unicycle's a: the speed lags
    a t by about the servo's time constant (~12 ms), where the target v + a dt (anchored at the
    measured speed) gives only a fraction of a."""
    from cbfkit_mj.hsr import physics as P
    from cbfkit_mj.hsr.plants import make_plant

    model = P.build_model()
    b = make_plant("mujoco", model=model, nthread=1)
    dt = b.dt
    accel = np.array([0.4, -0.5])  # from rest forward; braking from 0.2 m/s
    robot0 = np.array([[0.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.2, 0.0]])
    far = np.full((2, 1, 2), 5.0)  # (B, H = 1, 2)
    speeds = {}
    for name in ("integrated", "anchored"):
        s = b.reset(robot0[:, None], far)
        v_ref = robot0[:, 2].copy()
        vs = []
        for _ in range(30):
            v = b.observe(s)[0][:, 0, 2]
            v_ref = (
                np.asarray(HCMD.speed_command(v_ref, v, accel, dt, 0.222), float)
                if name == "integrated"
                else v + accel * dt
            )
            wheels = np.asarray(P.unicycle_to_wheels(v_ref, np.zeros(2)), float)[:, None]
            s = b.step(s, wheels, far)
            vs.append(b.observe(s)[0][:, 0, 2])
        speeds[name] = np.array(vs)
    t = dt * np.arange(1, 31)
    ideal = robot0[:, 2] + accel * t[:, None]
    late = t >= 0.1
    lag = (ideal - speeds["integrated"])[late] / accel  # [s]
    assert np.all((lag > 0.0) & (lag < 0.03))
    # the anchored target realises well under the commanded acceleration
    realised = (speeds["anchored"][-1] - speeds["anchored"][9]) / (t[-1] - t[9])
    assert np.all(np.abs(realised) < 0.8 * np.abs(accel))


# --- the controller ----------------------------------------------------------------------------


@pytest.mark.parametrize("kind", ["cbf", "robust_cbf"])
def test_cbf_qp_keeps_every_barrier_row_and_the_box(kind):
    s = Scenario()
    ctrl = jax.jit(jax.vmap(HC.make_controller(s, kind), in_axes=(None, 0, None)))
    funcs = HC.barrier_functions(s)
    dyn = HC.joint_dynamics()
    alphas = np.array([s.controller.alpha] * 5 + [s.controller.speed_alpha])
    rng = np.random.default_rng(3)
    n = 256
    x = np.zeros((n, 8), np.float32)
    x[:, 0] = rng.uniform(0.0, 4.0, n)
    x[:, 1] = rng.uniform(-0.5, 0.5, n)
    x[:, 2] = rng.uniform(-0.2, 0.2, n)
    x[:, 3] = rng.uniform(-1.0, 1.0, n)
    x[:, 4] = x[:, 0] + rng.uniform(0.5, 3.0, n)
    x[:, 5] = rng.uniform(-2.0, 2.0, n)
    x[:, 6:8] = rng.normal(size=(n, 2)) * 0.3
    sched = HT.kalman_schedule(s.simulation.dt, 0.03, 0.02, 0.5, 200)
    cov = HT.scheduled_covariance(sched, 200)  # the settled filter
    u, data = ctrl(0.0, jnp.asarray(x), cov)
    u, status = np.asarray(u), np.asarray(data["status"])
    tube = np.asarray(data["tube"])[:, 0]  # (n, O = 1, 2): the one person's radii
    k = HC.sigma_multiplier(s, kind)
    np.testing.assert_allclose(tube[:, 0], k * np.sqrt(sched.cov[200, 0]), rtol=1e-5)
    np.testing.assert_allclose(tube[:, 1], k * np.sqrt(sched.cov[200, 2]), rtol=1e-5)
    lim = HC.control_limits(s)
    assert np.all(np.abs(u) <= lim + 1e-6)
    solved = (status == 0) & (np.asarray(data["fallback"]) == HC.FALLBACK_NONE)
    assert solved.mean() > 0.6

    def rows(xi, ti, ui):
        x12 = jnp.concatenate([xi, ti, jnp.zeros(2, xi.dtype)])
        f, g = dyn(xi)
        out = []
        for h in funcs:
            grad = jax.grad(h, argnums=1)(0.0, x12)[:8]
            out.append(jnp.stack([grad @ f + grad @ g @ ui, h(0.0, x12)]))
        return jnp.stack(out)

    r = np.asarray(jax.jit(jax.vmap(rows))(jnp.asarray(x), jnp.asarray(tube), jnp.asarray(u)))
    lhs, hval = r[..., 0], r[..., 1]
    np.testing.assert_allclose(hval, np.asarray(data["h"]), rtol=1e-5, atol=1e-6)
    ok = lhs >= -alphas[None] * hval - 1e-4 * (1 + np.abs(lhs))
    assert ok[solved].all()
    # where the nominal input already satisfies every row the QP returns it
    free = solved & np.all(np.abs(np.asarray(data["u_nom"])) < lim, axis=1)
    agree = np.all(np.abs(u - np.asarray(data["u_nom"])) < 1e-5, axis=1)
    assert agree[free].mean() > 0.3


def test_lqr_gain_is_stabilising():
    s = Scenario()
    K = HC.lqr_gain(s)
    vr, d = s.robot.v_max, C.BASE_OFFSET
    A = np.array([[0, 0, 1, 0], [0, 0, 0, vr], [0, 0, 0, 0], [0, 0, 0, 0]], float)
    B = np.array([[0, 0], [0, d], [1, 0], [0, 1]], float)
    assert np.max(np.linalg.eigvals(A - B @ K).real) < 0


def test_trial_init_jitters_the_start_within_bounds():
    s = Scenario()
    inits = jax.jit(jax.vmap(lambda k: trial_init(k, s)))(trial_keys(0, 64))
    r0 = np.asarray(inits.robot0)[:, 0]  # (B, M = 1, 4): the one robot
    centre = r0[:, :2] + C.BASE_OFFSET * np.stack([np.cos(r0[:, 3]), np.sin(r0[:, 3])], 1)
    jit = np.array(s.robot.start_jitter)
    assert np.all(np.abs(centre - np.array(s.robot.start[:2])) <= jit[:2] + 1e-6)
    assert np.all(np.abs(r0[:, 3] - s.robot.start[2]) <= jit[2] + 1e-6)
    assert np.all(r0[:, 2] == 0.0)


# --- closed loop -------------------------------------------------------------------------------


def test_unicycle_cbf_is_safe_where_the_nominal_collides():
    keys = trial_keys(0, 8)
    cbf = simulate(SHORT, keys, "unicycle", "cbf")
    nom = simulate(SHORT, keys, "unicycle", "nominal")
    assert cbf.record.robot.shape == (8, SHORT.simulation.num_steps, 1, 4)
    rec = single(cbf.record)
    assert not cbf.metrics.collision.any()
    assert cbf.metrics.min_distance.min() > SHORT.collision_distance
    assert cbf.metrics.goal_reached.all()
    assert not cbf.metrics.corridor_violation.any()
    assert nom.metrics.collision.sum() >= 4  # the careless human walks into the nominal robot
    assert nom.metrics.goal_reached.all()
    # the robot never exceeds its top speed, the inputs their box
    assert np.abs(rec.robot[..., 2]).max() <= SHORT.robot.v_max + 1e-6
    assert np.all(np.abs(rec.u) <= HC.control_limits(SHORT) + 1e-6)
    # metrics are the reductions of the records
    np.testing.assert_allclose(cbf.metrics.min_distance, rec.distance.min(axis=1), rtol=1e-6)
    infeasible = rec.status == 1
    m = cbf.metrics
    assert np.array_equal(m.qp_infeasible_steps, infeasible.sum(axis=1))
    assert np.array_equal(m.qp_infeasible_ff_steps, (infeasible & (rec.h[..., 0] < 0)).sum(1))
    for part in (m.qp_infeasible_wall_steps, m.qp_infeasible_speed_steps):
        assert np.all(part <= m.qp_infeasible_steps)
    first = np.where(
        infeasible.any(axis=1), np.argmax(infeasible, axis=1) * SHORT.simulation.dt, np.inf
    )
    np.testing.assert_allclose(m.qp_infeasible_first_t, first, rtol=1e-6)
    # the controller sees the estimate, not the truth, and the estimate is close to it
    err = np.linalg.norm(rec.human_est[:, 50:, :2] - rec.human[:, 50:], axis=-1)
    assert 0.0 < err.mean() < 0.03
    assert np.any(rec.measurement != rec.human)


def test_same_keys_same_trials_in_any_batch():
    keys = trial_keys(0, 8)
    a = simulate(SHORT, keys, "unicycle", "cbf")
    b = simulate(SHORT, keys, "unicycle", "cbf")  # the cached program, the same answer
    for name in METRIC_NAMES:
        np.testing.assert_array_equal(getattr(a.metrics, name), getattr(b.metrics, name))
    full = simulate(SHORT, keys, "unicycle", "nominal")
    half = simulate(SHORT, keys[4:], "unicycle", "nominal")  # (the Monte Carlo test's chunks)
    np.testing.assert_allclose(half.metrics.min_distance, full.metrics.min_distance[4:], atol=1e-5)
    np.testing.assert_array_equal(half.metrics.collision, full.metrics.collision[4:])


def test_segments_do_not_change_the_result():
    n = SHORT.simulation.num_steps
    assert n % segment_length(n) == 0 and segment_length(n) < n
    keys = trial_keys(0, 8)
    a = simulate(SHORT, keys, "unicycle", "nominal")
    b = simulate(SHORT, keys, "unicycle", "nominal", segment_steps=n, record=False)
    assert b.record is None  # metrics only: reduced in the carry
    for name in METRIC_NAMES:
        np.testing.assert_allclose(getattr(b.metrics, name), getattr(a.metrics, name), atol=1e-6)
    np.testing.assert_allclose(
        b.metrics.min_distance, single(a.record).distance.min(axis=1), atol=1e-6
    )
    with pytest.raises(ValueError, match="segment_steps"):
        simulate(SHORT, keys, "unicycle", "nominal", segment_steps=7)


def test_monte_carlo_reduces_chunks_and_keeps_the_worst():
    res = run_monte_carlo(SHORT, 12, seed=0, backend="unicycle", controller="nominal")
    assert res.trials == 12 and res.collision.shape == (12,)
    assert len(res.chunk_wall_s) == 2  # chunks of 8, the last one padded
    tr = res.trajectories
    worst = np.argsort(res.min_distance, kind="stable")[:2]
    assert set(worst) | {0, 1} == set(tr.trial_index.tolist())
    for k, i in enumerate(tr.trial_index):
        assert tr.distance[k].min() == pytest.approx(res.min_distance[i], abs=1e-6)
    small = run_monte_carlo(
        SHORT, 12, seed=0, backend="unicycle", controller="nominal", chunk_size=4
    )
    np.testing.assert_allclose(small.min_distance, res.min_distance, atol=1e-5)
    np.testing.assert_array_equal(small.collision, res.collision)
    s = summarize(res)
    assert s["trials"] == 12 and s["collisions"] == int(res.collision.sum())
    assert s["qp_infeasible_steps"] == 0 and "nominal" in s["qp_infeasible_explanation"]
    assert s["collision_rate"] == pytest.approx(res.collision.mean())
    off = run_monte_carlo(
        SHORT, 4, seed=0, backend="unicycle", controller="nominal", first_trial=5, chunk_size=4
    )
    np.testing.assert_allclose(off.min_distance, res.min_distance[5:9], atol=1e-5)
    assert off.trajectories.trial_index.tolist()[:2] == [5, 6]


def test_infeasible_steps_are_explained_in_the_summary():
    s = Scenario()
    base = {
        "controller": "cbf",
        "trials": 10,
        "steps_per_trial": 100,
        "qp_infeasible_steps": 0,
        "qp_infeasible_trials": 0,
    }
    assert "feasible at every one of the 1000" in explain_infeasible(base, s)
    assert "nominal" in explain_infeasible(base | {"controller": "nominal"}, s)
    some = base | {
        "qp_infeasible_steps": 12,
        "qp_infeasible_trials": 2,
        "qp_infeasible_ff_steps": 11,
        "qp_infeasible_wall_steps": 9,
        "qp_infeasible_speed_steps": 3,
        "qp_infeasible_early_trials": 1,
        "collisions_in_infeasible_trials": 0,
        "qp_infeasible_min_distance": 0.55,
        "qp_infeasible_first_t_min": 4.5,
    }
    text = explain_infeasible(some, s)
    for piece in (
        "12 of 1000 control steps (2 of 10 trials)",
        "at 11 of these steps h_ff < 0",
        "corridor condition (h_r1..h_r4) at 9 steps",
        "the speed limit at 3",
        "In 1 of the 2 trials the first came within 1 s",
        "0 of these 2 trials collided",
        "0.550 m",
        "t = 4.50 s",
    ):
        assert piece in text, piece


def test_mujoco_backend_tracks_the_unicycle_model_and_is_safe():
    keys = trial_keys(0, 8)
    uni = simulate(SHORT, keys, "unicycle", "cbf")
    muj = simulate(SHORT, keys, "mujoco", "cbf", nthread=1)
    assert not muj.metrics.collision.any() and not muj.metrics.contact.any()
    assert muj.metrics.goal_reached.all()
    np.testing.assert_allclose(muj.record.robot[:, 0], uni.record.robot[:, 0], atol=1e-6)
    assert muj.record.robot.shape[2] == 1
    # same controller on the wheeled MuJoCo base: the same paths up to the wheel servo's lag
    # (tau ~ 12 ms: ~3 mm at top speed) until the first encounter with the human (where small
    # differences may change decisions). The speed target integrates the commanded
    # acceleration (controller.speed_command); anchored at the measured speed instead
    # (v + a dt) the servo realised ~70 % of each acceleration and the paths drifted ~6 cm apart.
    k = int(3.0 / SHORT.simulation.dt)
    gap = np.linalg.norm(muj.record.robot[:, :k, 0, :2] - uni.record.robot[:, :k, 0, :2], axis=-1)
    assert gap.max() < 0.005
    # same keys, same trials (the batches are reused, the state is loaded anew)
    again = simulate(SHORT, keys, "mujoco", "cbf", nthread=1)
    for name in METRIC_NAMES:
        np.testing.assert_array_equal(getattr(again.metrics, name), getattr(muj.metrics, name))
    np.testing.assert_array_equal(again.record.robot, muj.record.robot)


def test_mjx_fused_loop_traces_with_the_shapes_of_the_others():
    """The GPU path's programs, traced (not compiled: the numeric comparison below needs ~20 s of
    MJX compilation on a CPU) for a batch of 3: the same carry, metrics and records."""
    from cbfkit_mj.hsr.closed_loop import _fused_programs

    short = replace(SHORT, simulation={"duration": 0.5})
    keys = trial_keys(0, 3)
    shapes = {}
    for backend in ("mjx", "unicycle"):
        start, segment = _fused_programs(short, backend, "cbf", True, 10)
        inits, carry = jax.eval_shape(start, keys)
        carry, rec = jax.eval_shape(segment, inits, carry, jnp.int32(0))
        shapes[backend] = (
            jax.tree.map(lambda a: (a.shape, a.dtype), carry[1]),
            jax.tree.map(lambda a: (a.shape, a.dtype), rec),
        )
    assert shapes["mjx"] == shapes["unicycle"]
    assert shapes["mjx"][1].robot == ((3, 10, 1, 4), jnp.float32)


@pytest.mark.slow
@pytest.mark.skipif(
    os.environ.get("CBFKIT_MJ_SLOW") != "1",
    reason="MJX closed loop (~20 s of compilation on a CPU): set CBFKIT_MJ_SLOW=1",
)
def test_mjx_backend_agrees_with_mujoco():
    short = replace(SHORT, simulation={"duration": 1.0})
    keys = trial_keys(0, 2)
    mjx_run = simulate(short, keys, "mjx", "nominal")
    muj = simulate(short, keys, "mujoco", "nominal", nthread=1)
    np.testing.assert_allclose(mjx_run.record.robot[..., :2], muj.record.robot[..., :2], atol=1e-3)


@pytest.mark.slow
@pytest.mark.skipif(
    os.environ.get("CBFKIT_MJ_SLOW") != "1",
    reason="the 1024-trial must-show (~1 min per controller on 2 cores): set "
    "CBFKIT_MJ_SLOW=1, or run benchmarks/bench_hsr.py --montecarlo",
)
def test_default_scenario_1024_trials_zero_collisions():
    """The must-show claim (about a minute per controller on 2 CPU cores with MuJoCo C)."""
    s = Scenario()
    cbf = run_monte_carlo(s, 1024, seed=0, backend="mujoco", controller="cbf")
    assert int(cbf.collision.sum()) == 0
    assert cbf.goal_reached.mean() >= 0.9
    assert not cbf.corridor_violation.any()
    nom = run_monte_carlo(s, 1024, seed=0, backend="mujoco", controller="nominal")
    assert nom.collision.mean() > 0.3

"""Estimation-aware barriers against closed forms and reference computations."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

from cbfkit_mj.certificates.future_focused import (
    future_focused,
    future_focused_tube,
    tube_minimum,
)
from cbfkit_mj.certificates.uncertainty import (
    chi_radius,
    chi_tail,
    ellipsoid_margin,
    error_radius,
    gaussian_quantile,
    max_eigenvalue_2x2,
    measurement_robust,
    risk_bounded,
)
from cbfkit_mj.hsr import commands as HCMD
from cbfkit_mj.hsr import constants as C
from cbfkit_mj.hsr import controller as HC
from cbfkit_mj.hsr import tracking as HT
from cbfkit_mj.hsr.scenario import Scenario, replace


def _random_spd(rng: np.random.Generator, n: int, scale: float = 1.0) -> np.ndarray:
    a = rng.normal(size=(n, n)) * scale
    return a @ a.T + 1e-3 * np.eye(n)


# --- probabilities -------------------------------------------------------------------------------


def test_radii_and_quantiles_are_the_closed_forms():
    for p in (0.5, 0.05, 1e-3):
        assert chi_radius(p, 2) == pytest.approx(math.sqrt(2 * math.log(1 / p)), rel=1e-12)
        assert chi_tail(chi_radius(p, 2), 2) == pytest.approx(p, rel=1e-10)
        assert chi_tail(1.7, 2) == pytest.approx(math.exp(-(1.7**2) / 2), rel=1e-12)
        # one dimension: |z| > r is two normal tails
        assert chi_radius(p, 1) == pytest.approx(gaussian_quantile(p / 2), rel=1e-10)
        assert gaussian_quantile(p) == pytest.approx(stats.norm.ppf(1 - p), rel=1e-12)
    with pytest.raises(ValueError, match="p must be a probability"):
        chi_radius(1.5)
    with pytest.raises(ValueError, match="dim must be an integer"):
        chi_tail(1.0, 0)
    with pytest.raises(ValueError, match="k must be >= 0, got -1.0"):
        measurement_robust(lambda t, x: x[0], -1.0)


def test_max_eigenvalue_2x2_matches_eigvalsh():
    rng = np.random.default_rng(0)
    m = np.stack([_random_spd(rng, 2) for _ in range(200)])
    m[:20] = np.eye(2) * 0.3  # repeated eigenvalue
    got = np.asarray(max_eigenvalue_2x2(jnp.asarray(m, jnp.float32)))
    np.testing.assert_allclose(got, np.linalg.eigvalsh(m)[:, -1], rtol=1e-5)
    cov = _random_spd(rng, 4)
    want = 2.5 * math.sqrt(np.linalg.eigvalsh(cov[np.ix_([2, 3], [2, 3])])[-1])
    assert float(error_radius(jnp.asarray(cov), (2, 3), 2.5)) == pytest.approx(want, rel=1e-5)
    want3 = 2.0 * math.sqrt(np.linalg.eigvalsh(cov[:3, :3])[-1])
    assert float(error_radius(jnp.asarray(cov), (0, 1, 2), 2.0)) == pytest.approx(want3, rel=1e-5)


# --- the linear tightening -----------------------------------------------------------------------


def test_measurement_robust_is_the_ellipsoid_minimum_of_an_affine_barrier():
    rng = np.random.default_rng(1)
    for _ in range(10):
        a, b = rng.normal(size=4), float(rng.normal())
        cov = _random_spd(rng, 4, 0.3)
        k = float(rng.uniform(0.5, 3.0))
        h = lambda t, x, a=a, b=b: jnp.dot(jnp.asarray(a, x.dtype), x) + b
        xhat = rng.normal(size=4)
        got = float(measurement_robust(h, k)(0.0, jnp.asarray(xhat), jnp.asarray(cov)))
        want = a @ xhat + b - k * math.sqrt(a @ cov @ a)
        assert got == pytest.approx(want, rel=1e-5, abs=1e-5)
        # the minimum over the k-sigma ellipsoid, by sampling its boundary, from above
        chol = np.linalg.cholesky(cov)
        z = rng.normal(size=(20000, 4))
        e = k * (chol @ (z / np.linalg.norm(z, axis=1, keepdims=True)).T).T
        sampled = (xhat + e) @ a + b
        assert sampled.min() >= want - 1e-9
        # and it is attained at e* = -k P a / sqrt(a' P a)
        e_star = -k * cov @ a / math.sqrt(a @ cov @ a)
        assert (xhat + e_star) @ a + b == pytest.approx(want, abs=1e-9)


def test_measurement_robust_reads_only_the_estimated_entries():
    h = lambda t, x: 2.0 * x[0] - x[1] + 3.0 * x[2]
    cov = jnp.asarray([[0.04, 0.0], [0.0, 0.09]])
    got = float(measurement_robust(h, 2.0, indices=(1, 2))(0.0, jnp.zeros(3), cov))
    assert got == pytest.approx(-2.0 * math.sqrt(0.04 * 1 + 0.09 * 9), rel=1e-6)
    assert float(ellipsoid_margin(jnp.asarray([1.0, 0.0]), cov, 3.0)) == pytest.approx(0.6)


def test_risk_bounded_gives_probability_p_for_a_gaussian_error():
    """At ``htilde = 0`` the true barrier is negative with probability exactly ``p``."""
    p = 0.05
    a = np.array([1.0, -2.0, 0.5])
    cov = np.diag([0.01, 0.02, 0.04])
    h = lambda t, x: jnp.dot(jnp.asarray(a, x.dtype), x) + 1.0
    ht = risk_bounded(h, p)
    # shift the estimate along a until htilde = 0
    x0 = jnp.zeros(3)
    shift = float(ht(0.0, x0, jnp.asarray(cov))) / float(a @ a)
    xhat = -shift * a
    assert float(ht(0.0, jnp.asarray(xhat, jnp.float32), jnp.asarray(cov))) == pytest.approx(
        0.0, abs=1e-5
    )
    n = 200_000
    e = jax.random.multivariate_normal(jax.random.key(0), jnp.zeros(3), jnp.asarray(cov), (n,))
    frac = float(jnp.mean((xhat + e) @ a + 1.0 < 0))
    half = 4 * math.sqrt(p * (1 - p) / n)  # 4 binomial standard deviations
    assert abs(frac - p) < half


# --- the tube barrier ----------------------------------------------------------------------------


def test_tube_minimum_is_the_minimum_over_a_fine_grid():
    rng = np.random.default_rng(2)
    f = jax.jit(jax.vmap(tube_minimum, in_axes=(0, 0, None, 0, 0)))
    n, T = 2000, 3.0
    r0 = rng.normal(size=(n, 2)) * 1.5
    w = rng.normal(size=(n, 2)) * 0.5
    w[:100] = 0.0  # nobody moves
    radius = rng.uniform(0.3, 0.8, n)
    growth = rng.uniform(0.0, 0.4, n)
    growth[100:600] = 0.0  # the plain future-focused case
    tau, val = (
        np.asarray(a)
        for a in f(jnp.asarray(r0), jnp.asarray(w), T, jnp.asarray(radius), jnp.asarray(growth))
    )
    grid = np.linspace(0.0, T, 30001)
    r = r0[:, None, :] + grid[None, :, None] * w[:, None, :]
    obj = np.sum(r * r, -1) - (radius[:, None] + grid[None] * growth[:, None]) ** 2
    np.testing.assert_allclose(val, obj.min(1), rtol=2e-4, atol=2e-5)
    # the reported minimiser attains the minimum
    at = np.sum((r0 + tau[:, None] * w) ** 2, -1) - (radius + tau * growth) ** 2
    np.testing.assert_allclose(at, val, rtol=2e-4, atol=2e-5)
    assert np.all((tau >= 0) & (tau <= T))


def test_tube_with_zero_radii_is_the_future_focused_barrier():
    rng = np.random.default_rng(3)
    x = jnp.asarray(rng.normal(size=(500, 8)), jnp.float32)
    hf = jax.vmap(future_focused(3.0, 0.565, offset=0.11), in_axes=(None, 0))(0.0, x)
    ht = jax.vmap(future_focused_tube(3.0, 0.565, offset=0.11), in_axes=(None, 0, None, None))(
        0.0, x, 0.0, 0.0
    )
    np.testing.assert_allclose(np.asarray(ht), np.asarray(hf), rtol=1e-6, atol=1e-6)


def test_tube_barrier_keeps_the_true_future_focused_barrier_nonnegative():
    """``h_tube(xhat) >= 0`` and errors within the radii imply ``h_ff(x) >= 0`` (worst case)."""
    rng = np.random.default_rng(4)
    T, R, d = 3.0, 0.565, 0.11
    tube = jax.jit(jax.vmap(future_focused_tube(T, R, d), in_axes=(None, 0, 0, 0)))
    hff = jax.jit(jax.vmap(future_focused(T, R, d), in_axes=(None, 0)))
    n = 20000
    x = np.zeros((n, 8), np.float32)
    x[:, 2] = rng.uniform(-0.22, 0.22, n)
    x[:, 3] = rng.uniform(-np.pi, np.pi, n)
    x[:, 4:6] = rng.uniform(-3.0, 3.0, (n, 2))
    x[:, 6:8] = rng.normal(size=(n, 2)) * 0.5
    eps_p = rng.uniform(0.0, 0.1, n).astype(np.float32)
    eps_v = rng.uniform(0.0, 0.2, n).astype(np.float32)
    safe = np.asarray(tube(0.0, jnp.asarray(x), jnp.asarray(eps_p), jnp.asarray(eps_v))) >= 0
    assert safe.mean() > 0.3
    # errors on the boundary of the allowed set, in random directions
    ang = rng.uniform(0, 2 * np.pi, (n, 2))
    xt = x.copy()
    xt[:, 4:6] += eps_p[:, None] * np.stack([np.cos(ang[:, 0]), np.sin(ang[:, 0])], 1)
    xt[:, 6:8] += eps_v[:, None] * np.stack([np.cos(ang[:, 1]), np.sin(ang[:, 1])], 1)
    h_true = np.asarray(hff(0.0, jnp.asarray(xt)))
    assert np.all(h_true[safe] >= -1e-5)
    # and it is not vacuous: the plain barrier on the estimate is broken by such errors
    unsafe_plain = np.asarray(hff(0.0, jnp.asarray(x))) >= 0
    assert np.any(unsafe_plain & ~safe & (h_true < 0))


# --- the HSR controller's use of them ------------------------------------------------------------


def test_sigma_multipliers_of_the_kinds():
    s = Scenario()
    assert HC.sigma_multiplier(s, "cbf") == 0.0
    assert HC.sigma_multiplier(s, "nominal") == 0.0
    assert HC.sigma_multiplier(s, "robust_cbf") == s.controller.sigma_bound
    s2 = replace(s, controller={"risk": 0.01})
    assert HC.sigma_multiplier(s2, "risk_cbf") == pytest.approx(math.sqrt(2 * math.log(200)))


def test_scheduled_covariance_is_the_filter_covariance():
    dt, s, q, sv = 0.01, 0.03, 0.02, 0.5
    sched = HT.kalman_schedule(dt, s, q, sv, 50)
    rng = np.random.default_rng(5)
    z, c = HT.cv_kalman_prior(jnp.asarray([1.0, 2.0]), s, sv)
    np.testing.assert_allclose(
        np.asarray(HT.scheduled_covariance(sched, 0, jnp.float32)), np.asarray(c), rtol=1e-6
    )
    for k in range(1, 51):
        z, c = HT.cv_kalman_update(z, c, jnp.asarray(rng.normal(size=2)), dt, s, q)
        np.testing.assert_allclose(
            np.asarray(HT.scheduled_covariance(sched, k, jnp.float32)),
            np.asarray(c),
            rtol=2e-3,
            atol=1e-9,
        )


@pytest.mark.parametrize("kind", ["cbf", "robust_cbf", "risk_cbf"])
def test_a_person_inside_the_safe_distance_is_never_approached(kind):
    """Robot at rest (or moving), static person inside R: the speed target never grows toward
    them, and a robot at rest is never commanded toward them."""
    s = Scenario()
    ctrl = jax.jit(jax.vmap(HC.make_controller(s, kind), in_axes=(None, 0, None)))
    rng = np.random.default_rng(6)
    n = 2048
    th = rng.uniform(-np.pi, np.pi, n)
    x = np.zeros((n, 8), np.float32)
    x[:, :2] = rng.uniform(0.0, 3.0, (n, 2)) * np.array([1.0, 0.2])
    x[:, 2] = np.where(rng.uniform(size=n) < 0.5, 0.0, rng.uniform(-0.2, 0.2, n))
    x[:, 3] = th
    centre = x[:, :2] + 0.11 * np.stack([np.cos(th), np.sin(th)], 1)
    ang = rng.uniform(-np.pi, np.pi, n)
    dist = rng.uniform(0.47, s.safe_distance - 1e-3, n)
    x[:, 4:6] = centre + dist[:, None] * np.stack([np.cos(ang), np.sin(ang)], 1)
    cov = HT.scheduled_covariance(HT.kalman_schedule(0.01, 0.03, 0.02, 0.5, 300), 300)
    u, data = ctrl(0.0, jnp.asarray(x), cov)
    toward = np.asarray(data["toward"])
    fwd = np.cos(ang - th)  # forward motion's component toward the person
    np.testing.assert_array_equal(toward, np.sign(fwd).astype(np.float32))
    v = x[:, 2]
    v_cmd = np.asarray(
        jax.vmap(
            lambda vr, vv, a, tw: HCMD.speed_command(vr, vv, a, 0.01, s.robot.v_max, toward=tw)
        )(jnp.asarray(v), jnp.asarray(v), u[:, 0], data["toward"])
    )
    approach = v_cmd * fwd
    assert np.all(approach <= np.maximum(v * fwd, 0.0) + 1e-7)  # never gains speed toward
    at_rest = v == 0.0
    assert np.all(approach[at_rest] <= 0.0)
    # the turn never swings the centre toward the person
    lateral = np.sin(ang - th)  # e_perp . n
    assert np.all(np.asarray(u[:, 1]) * lateral <= 1e-7)


def test_an_infeasible_qp_brakes_within_the_limits():
    s = Scenario()
    robot = jnp.asarray([0.0, 0.0, 0.2, 0.0])
    person, reach = jnp.asarray([[3.0, 0.0]]), jnp.asarray([s.safe_distance])

    def guard(robot, u, infeasible):
        return HCMD.passive_safety(s, robot, person, reach, jnp.asarray(u), infeasible, 0.01)

    u, toward, fb = guard(robot, [0.5, 0.3], jnp.asarray(True))
    np.testing.assert_allclose(np.asarray(u), [-s.robot.a_max, 0.3])
    assert int(fb) == HC.FALLBACK_BRAKE and float(toward) == 0.0
    robot = robot.at[2].set(0.002)
    u, _, _ = guard(robot, [0.5, 0.3], jnp.asarray(True))
    assert float(u[0]) == pytest.approx(-0.2)  # exactly to a stop in one period
    u, _, fb = guard(robot, [0.1, 0.3], jnp.asarray(False))
    np.testing.assert_allclose(np.asarray(u), [0.1, 0.3])
    assert int(fb) == HC.FALLBACK_NONE


def test_the_guard_closes_both_directions_between_two_obstacles():
    """Someone inside the reach ahead and someone behind: the base may only brake (toward = 2),
    and the speed target then stays between min(v, 0) and max(v, 0); one obstacle behind alone
    floors the target (toward = -1) and leaves forward motion free."""
    s = Scenario()
    dt = 0.01
    robot = jnp.asarray([0.0, 0.0, 0.1, 0.0])  # centre at (BASE_OFFSET, 0), heading +x
    cx = C.BASE_OFFSET
    both = jnp.asarray([[cx + 0.5, 0.0], [cx - 0.5, 0.0]])
    reach = jnp.asarray([0.6, 0.6])
    u, toward, fb = HCMD.passive_safety(
        s, robot, both, reach, jnp.asarray([0.4, 0.0]), jnp.asarray(False), dt
    )
    brake = max(-0.1 / dt, -s.robot.a_max)
    assert float(toward) == 2.0 and float(u[0]) == pytest.approx(brake)
    assert int(fb) == HC.FALLBACK_GUARD
    cmd = HCMD.speed_command(0.1, 0.1, 0.4, dt, s.robot.v_max, toward=toward)
    assert float(cmd) == pytest.approx(0.1)  # never more speed, either way
    behind = both[1:]
    u, toward, _ = HCMD.passive_safety(
        s, robot, behind, reach[1:], jnp.asarray([0.4, 0.0]), jnp.asarray(False), dt
    )
    assert float(toward) == -1.0 and float(u[0]) == pytest.approx(0.4)
    far = jnp.asarray([[cx + 5.0, 0.0], [cx - 5.0, 0.0]])
    u, toward, fb = HCMD.passive_safety(
        s, robot, far, reach, jnp.asarray([0.4, 0.0]), jnp.asarray(False), dt
    )
    assert float(toward) == 0.0 and int(fb) == HC.FALLBACK_NONE


def test_turn_command_slews_the_yaw_rate():
    w = HCMD.turn_command(jnp.asarray([0.0, 0.5, -1.0]), jnp.asarray([1.0, 0.51, 1.0]), 0.01, 4.0)
    np.testing.assert_allclose(np.asarray(w), [0.04, 0.51, -0.96], rtol=1e-6)


def test_the_stop_zone_stops_the_base_for_someone_it_cannot_outrun():
    """stopping_guard: a walker behind the base, closing at 0.4 m/s (faster than v_max), within
    contact + error + (speed + error) (|v| / a_max + 2 dt) + STOP_MARGIN: the base brakes in
    either direction (toward = 2) and the speed target never exceeds the current speed; just
    outside the zone it drives on (the walker is behind: forward is free). A robot obstacle at
    rest (speed known exactly, zero) has no stop zone; one driving at 0.1 m/s has."""
    s = replace(Scenario(), controller={"stopping_guard": True})
    dt, a_max = 0.01, s.robot.a_max
    v = 0.2
    robot = jnp.asarray([0.0, 0.0, v, 0.0])
    cx = C.BASE_OFFSET
    contact, err_p, err_v, speed = 0.465, 0.03, 0.1, 0.4
    zone = contact + err_p + (speed + err_v) * (v / a_max + 2 * dt) + HCMD.STOP_MARGIN
    u_qp = jnp.asarray([0.4, 0.0])

    def guard(d, vel, ev):
        return HCMD.passive_safety(
            s,
            robot,
            jnp.asarray([[cx - d, 0.0]]),
            jnp.asarray([0.0]),  # no reach: only the stop zone acts
            u_qp,
            jnp.asarray(False),
            dt,
            jnp.asarray([vel]),
            contact_reach=jnp.asarray([contact + err_p]),
            velocity_error=jnp.asarray([ev]),
        )

    u, toward, fb = guard(zone - 1e-3, [speed, 0.0], err_v)
    assert float(toward) == 2.0 and int(fb) == HC.FALLBACK_GUARD
    assert float(u[0]) == pytest.approx(max(-v / dt, -a_max))
    cmd = HCMD.speed_command(v, v, u[0], dt, s.robot.v_max, toward=toward)
    assert float(cmd) <= v + 1e-7
    # in any heading: a walker moving sideways is as close to the base
    u, toward, _ = guard(zone - 1e-3, [0.0, speed], err_v)
    assert float(toward) == 2.0
    u, toward, fb = guard(zone + 1e-3, [speed, 0.0], err_v)
    assert float(toward) == 0.0 and int(fb) == HC.FALLBACK_NONE
    np.testing.assert_allclose(np.asarray(u), np.asarray(u_qp))
    # a robot at rest: no zone; moving: the zone of its speed
    u, toward, _ = guard(contact + err_p + HCMD.STOP_MARGIN - 1e-3, [0.0, 0.0], 0.0)
    assert float(toward) == 0.0
    u, toward, _ = guard(contact + err_p + HCMD.STOP_MARGIN - 1e-3, [0.1, 0.0], 0.0)
    assert float(toward) == 2.0
    # without the guard the zone is off
    off = HCMD.passive_safety(
        Scenario(),
        robot,
        jnp.asarray([[cx - 0.5, 0.0]]),
        jnp.asarray([0.0]),
        u_qp,
        jnp.asarray(False),
        dt,
        jnp.asarray([[speed, 0.0]]),
        contact_reach=jnp.asarray([contact + err_p]),
        velocity_error=jnp.asarray([err_v]),
    )
    assert float(off[1]) == 0.0

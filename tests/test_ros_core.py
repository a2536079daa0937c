"""The ROS bridge's pure core: no ROS import, messages are plain attribute objects."""

from __future__ import annotations

import math
import subprocess
import sys
from types import SimpleNamespace as NS

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cbfkit_mj.ros import core
from cbfkit_mj.ros.core import (
    BridgeState,
    HumanFilter,
    InputError,
    PlanarTransform,
    read_odometry,
    read_pose_stamped,
    read_twist,
    update_human_track,
)
from cbfkit_mj.ros.params import BridgeParams, Topics, load_params, params_from_mapping, resolve

angles = st.floats(-10.0, 10.0, allow_nan=False)
coords = st.floats(-50.0, 50.0, allow_nan=False)


def header(sec: int = 12, nsec: int = 500_000_000, frame: str = "odom") -> NS:
    return NS(stamp=NS(sec=sec, nanosec=nsec), frame_id=frame)


def odom_msg(
    x=1.0,
    y=2.0,
    yaw=0.3,
    v=0.1,
    omega=0.05,
    sec=12,
    nsec=500_000_000,
    frame="odom",
    child="base_footprint_wheel",
) -> NS:
    qx, qy, qz, qw = core.quaternion_from_yaw(yaw)
    return NS(
        header=header(sec, nsec, frame),
        child_frame_id=child,
        pose=NS(
            pose=NS(position=NS(x=x, y=y, z=0.0), orientation=NS(x=qx, y=qy, z=qz, w=qw)),
            covariance=[0.0] * 36,
        ),
        twist=NS(
            twist=NS(linear=NS(x=v, y=0.0, z=0.0), angular=NS(x=0.0, y=0.0, z=omega)),
            covariance=[0.0] * 36,
        ),
    )


def pose_msg(x=3.0, y=-1.0, sec=12, nsec=0, frame="world") -> NS:
    return NS(
        header=header(sec, nsec, frame),
        pose=NS(position=NS(x=x, y=y, z=1.0), orientation=NS(x=0.0, y=0.0, z=0.0, w=1.0)),
    )


def twist_msg(v=0.1, omega=0.2) -> NS:
    return NS(linear=NS(x=v, y=0.0, z=0.0), angular=NS(x=0.0, y=0.0, z=omega))


def params(**kw) -> BridgeParams:
    base = dict(
        controller="cbf",
        v_min=-0.222,
        v_max=0.222,
        omega_max=1.0,
        yaw_accel_max=4.0,
        human_position_std=0.01,
        human_accel_noise=0.5,
        human_velocity_std=0.5,
    )
    base.update(kw)
    return BridgeParams(**base)


def test_core_imports_no_ros():
    code = (
        "import sys, cbfkit_mj.ros, cbfkit_mj.ros.core, cbfkit_mj.ros.params, "
        "cbfkit_mj.ros.messages, cbfkit_mj.ros.control, cbfkit_mj.ros.cli; "
        "bad = [m for m in sys.modules if m.split('.')[0] in "
        "('rclpy', 'cyclonedds', 'jax', 'mujoco')]; print(bad); assert not bad"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr


# --- messages -> numbers ------------------------------------------------------------------------


def test_read_odometry_values():
    o = read_odometry(odom_msg(), "odom", "base_footprint_wheel")
    assert o.stamp == pytest.approx(12.5)
    assert (o.x, o.y, o.v, o.omega) == (1.0, 2.0, 0.1, 0.05)
    assert o.theta == pytest.approx(0.3, abs=1e-12)
    # leading slashes in frame names are ignored, an empty expected child frame accepts any
    assert read_odometry(odom_msg(frame="/odom", child="x"), "odom", "").x == 1.0


@pytest.mark.parametrize(
    "msg, reason",
    [
        (odom_msg(frame="map"), core.WRONG_FRAME),
        (odom_msg(child="base_link"), core.WRONG_FRAME),
        (odom_msg(x=float("nan")), core.NONFINITE),
        (odom_msg(v=float("inf")), core.NONFINITE),
        (odom_msg(omega="fast"), core.MALFORMED),
        (odom_msg(y=True), core.MALFORMED),
        (odom_msg(nsec=2_000_000_000), core.MALFORMED),
        (NS(header=header()), core.MALFORMED),
        (None, core.MALFORMED),
    ],
)
def test_read_odometry_rejects(msg, reason):
    with pytest.raises(InputError) as err:
        read_odometry(msg, "odom", "base_footprint_wheel")
    assert err.value.reason == reason
    assert err.value.kind == f"odometry:{reason}"


def test_zero_quaternion_is_malformed_for_odometry_but_not_for_a_position_fix():
    m = odom_msg()
    m.pose.pose.orientation = NS(x=0.0, y=0.0, z=0.0, w=0.0)
    with pytest.raises(InputError, match="zero norm"):
        read_odometry(m)
    p = pose_msg()
    p.pose.orientation = NS(x=0.0, y=0.0, z=0.0, w=0.0)
    assert read_pose_stamped(p, ("world",)).x == 3.0


def test_read_pose_and_twist():
    p = read_pose_stamped(pose_msg(frame="/world"), ("world",))
    assert (p.x, p.y, p.frame, p.stamp) == (3.0, -1.0, "world", 12.0)
    with pytest.raises(InputError, match="frame"):
        read_pose_stamped(pose_msg(frame="map"), ("world", "odom"))
    assert read_twist(twist_msg(0.1, -0.2)) == (0.1, -0.2)
    with pytest.raises(InputError) as err:
        read_twist(twist_msg(float("nan")), source="nominal")
    assert err.value.kind == "nominal:nonfinite"


@settings(max_examples=50, deadline=None)
@given(yaw=angles)
def test_yaw_quaternion_round_trip(yaw):
    q = core.quaternion_from_yaw(yaw)
    assert core.wrap_angle(core.yaw_from_quaternion(*q) - yaw) == pytest.approx(0.0, abs=1e-9)
    # the norm does not matter
    assert core.yaw_from_quaternion(*(3.0 * c for c in q)) == pytest.approx(
        core.yaw_from_quaternion(*q), abs=1e-12
    )


@settings(max_examples=50, deadline=None)
@given(q=st.tuples(*[st.floats(-1, 1)] * 4).filter(lambda q: sum(c * c for c in q) > 0.1))
def test_yaw_is_the_heading_of_the_projected_body_x_axis(q):
    from scipy.spatial.transform import Rotation

    x, y, z, w = q
    r = Rotation.from_quat([x, y, z, w]).as_matrix()
    if math.hypot(r[0, 0], r[1, 0]) < 1e-3:
        return  # x-axis vertical: no heading
    assert core.wrap_angle(
        core.yaw_from_quaternion(x, y, z, w) - math.atan2(r[1, 0], r[0, 0])
    ) == pytest.approx(0.0, abs=1e-9)


def test_stamp_round_trip():
    for t in (0.0, 12.5, 1.999999999, -0.25):
        sec, nsec = core.seconds_to_stamp(t)
        assert 0 <= nsec < 1_000_000_000
        assert sec + 1e-9 * nsec == pytest.approx(t, abs=1e-9)


# --- frames ---------------------------------------------------------------------------------


def test_planar_transform_known_values():
    T = PlanarTransform(1.0, 2.0, math.pi / 2)
    x, y, th = T.apply(1.0, 0.0, 0.0)
    assert (x, y, th) == pytest.approx((1.0, 3.0, math.pi / 2))
    assert T.rotate(1.0, 0.0) == pytest.approx((0.0, 1.0), abs=1e-12)


@settings(max_examples=50, deadline=None)
@given(tx=coords, ty=coords, yaw=angles, x=coords, y=coords, th=angles)
def test_planar_transform_inverse(tx, ty, yaw, x, y, th):
    T = PlanarTransform(tx, ty, yaw)
    bx, by, bth = T.inverse().apply(*T.apply(x, y, th))
    assert (bx, by) == pytest.approx((x, y), abs=1e-9)
    assert core.wrap_angle(bth - th) == pytest.approx(0.0, abs=1e-9)


def test_robot_state_is_the_axle_midpoint_in_the_world():
    T = PlanarTransform(0.5, -0.2, 0.3)
    o = read_odometry(odom_msg(x=1.0, y=2.0, yaw=0.4, v=0.15))
    x4 = core.robot_state(o, T, 0.11)
    cx, cy, th = T.apply(1.0, 2.0, 0.4)
    assert x4 == pytest.approx([cx - 0.11 * math.cos(th), cy - 0.11 * math.sin(th), 0.15, th])
    assert core.centre_pose(x4, 0.11) == pytest.approx((cx, cy, th))


# --- human filter ---------------------------------------------------------------------------


def test_human_filter_equals_the_scenario_kalman_filter():
    """Same recursion as cbfkit_mj.hsr.tracking.constant_velocity_kalman at a fixed period."""
    import jax
    import jax.numpy as jnp

    from cbfkit_mj.hsr.tracking import constant_velocity_kalman

    dt, s, q, sv = 0.02, 0.03, 0.5, 0.5
    est = constant_velocity_kalman(dt, s, q, sv)
    est = est._replace(init=jax.jit(est.init), step=jax.jit(est.step))
    rng = np.random.default_rng(0)
    ys = np.cumsum(rng.normal(size=(40, 2)) * 0.01, axis=0) + np.array([2.0, 1.0])
    z, c = est.init(jnp.asarray(ys[0], jnp.float32))
    track = update_human_track(None, 10.0, *ys[0], HumanFilter(s, q, sv))
    for k in range(1, len(ys)):
        z, c = est.step(None, jnp.asarray(ys[k], jnp.float32), z, None, c)
        track = update_human_track(track, 10.0 + k * dt, *ys[k], HumanFilter(s, q, sv))
    np.testing.assert_allclose(track.z, np.asarray(z), atol=2e-4)
    np.testing.assert_allclose(track.cov, np.asarray(c), rtol=2e-3, atol=1e-7)
    assert track.count == 40


def test_update_human_track_equals_cv_kalman_update_on_uneven_stamps():
    """The bridge's track is cv_kalman_prior + cv_kalman_update with dt from the stamps."""
    import jax.numpy as jnp

    from cbfkit_mj.hsr.tracking import cv_kalman_prior, cv_kalman_update

    s, q, sv = 0.03, 0.02, 0.5
    filt = HumanFilter(s, q, sv)
    rng = np.random.default_rng(3)
    stamps = 100.0 + np.cumsum(rng.choice([0.004, 0.01, 0.033, 0.2, 0.9], size=40))
    ys = (
        np.array([1.5, -0.5])
        + np.outer(stamps - 100.0, [0.4, 0.1])
        + rng.normal(scale=s, size=(40, 2))
    )
    track = update_human_track(None, float(stamps[0]), *ys[0], filt)
    z, c = cv_kalman_prior(jnp.asarray(ys[0], jnp.float32), s, sv)
    np.testing.assert_array_equal(track.z, np.asarray(z))
    np.testing.assert_array_equal(track.cov, np.asarray(c))
    for k in range(1, len(stamps)):
        dt = float(stamps[k] - stamps[k - 1])
        z, c = cv_kalman_update(z, c, jnp.asarray(ys[k], jnp.float32), dt, s, q)
        track = update_human_track(track, float(stamps[k]), *ys[k], filt)
        np.testing.assert_allclose(track.z, np.asarray(z), rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(track.cov, np.asarray(c), rtol=1e-4, atol=1e-9)
        assert track.stamp == stamps[k] and track.count == k + 1
    np.testing.assert_allclose(track.z[2:], [0.4, 0.1], atol=0.1)  # it did track the walker


def test_human_filter_tracks_a_walker_with_irregular_fixes():
    v = np.array([0.4, -0.3])
    rng = np.random.default_rng(1)
    stamps = np.cumsum(rng.uniform(0.005, 0.05, size=200))
    filt = HumanFilter(0.001, 0.5, 0.5)
    track = None
    for t in stamps:
        p = np.array([1.0, 2.0]) + v * t
        track = update_human_track(track, float(t), *p, filt)
    np.testing.assert_allclose(track.z[2:], v, atol=2e-3)
    np.testing.assert_allclose(track.z[:2], np.array([1.0, 2.0]) + v * stamps[-1], atol=1e-4)
    with pytest.raises(ValueError, match="increase"):
        update_human_track(track, float(stamps[-1]), 0.0, 0.0, filt)


# --- commands -------------------------------------------------------------------------------


def test_velocity_command_is_speed_command_and_turn_command():
    """v_cmd integrates a from the last target (not the measured speed) within the band around
    the measured speed; omega is slew limited; the bridge's own limits clamp both."""
    from cbfkit_mj.hsr import constants as hc
    from cbfkit_mj.hsr.commands import speed_command, turn_command

    band = hc.SPEED_COMMAND_BAND
    dt, lim = 0.05, (-0.2, 0.2, 1.0, 4.0)
    vc = core.velocity_command
    # from the target 0.12 (measured 0.1): 0.12 + 0.5 dt; omega from 0 at 4 rad/s^2
    assert vc(np.array([0.5, 0.3]), 0.1, 0.12, 0.0, dt, *lim) == (
        pytest.approx(0.145),
        pytest.approx(0.2),
    )
    assert vc(np.array([0.5, 0.3]), 0.1, 0.12, 0.25, dt, *lim)[1] == pytest.approx(0.3)
    assert vc(np.array([0.5, 0.0]), 0.1, 0.3, 0.0, dt, *lim)[0] == pytest.approx(0.1 + band)
    assert vc(np.array([10.0, -5.0]), 0.19, 0.2, -0.9, dt, *lim) == (0.2, -1.0)
    assert vc(np.array([-10.0, 0.0]), -0.19, -0.2, 0.0, dt, *lim)[0] == -0.2
    assert vc(np.array([1.0, 0.0]), 0.1, 0.1, 0.0, dt, -0.2, 0.11, 1.0, 4.0)[0] == 0.11
    # toward: a base at rest is never commanded toward the person, a moving one never faster
    assert vc(np.array([0.5, 0.0]), 0.0, 0.0, 0.0, dt, *lim, toward=1.0)[0] == 0.0
    assert vc(np.array([-0.5, 0.0]), 0.0, 0.0, 0.0, dt, *lim, toward=-1.0)[0] == 0.0
    assert vc(np.array([0.5, 0.0]), 0.1, 0.1, 0.0, dt, *lim, toward=1.0)[0] <= 0.1 + 1e-7
    assert vc(np.array([-0.5, 0.0]), 0.0, 0.0, 0.0, dt, *lim, toward=1.0)[0] < 0.0
    rng = np.random.default_rng(0)
    for _ in range(50):
        a, om, v, vr, wr = rng.uniform([-1, -2, -0.2, -0.2, -1], [1, 2, 0.2, 0.2, 1])
        tw = float(rng.choice([-1.0, 0.0, 1.0]))
        got = vc(np.array([a, om]), v, vr, wr, dt, *lim, toward=tw)
        want = (
            speed_command(vr, v, a, dt, 0.2, toward=tw),
            turn_command(wr, min(max(om, -1.0), 1.0), dt, 4.0),
        )
        assert got == (
            pytest.approx(float(want[0]), abs=1e-7),
            pytest.approx(float(want[1]), abs=1e-7),
        )
    assert core.nominal_from_twist(0.2, 0.1, v=0.1, dt=0.05) == pytest.approx([2.0, 0.1])


@settings(max_examples=30, deadline=None)
@given(v=st.floats(-0.3, 0.3), omega=st.floats(-1, 1), th=angles)
def test_twist_fields_move_the_centre_as_the_unicycle_moves_the_axle(v, omega, th):
    """Integrate the axle midpoint as a unicycle for a tiny dt; the centre's body-frame velocity
    is (v, d omega): what the lateral term commands to an omnidirectional base."""
    d, dt = 0.11, 1e-6
    x4 = np.array([0.3, -0.4, v, th])
    nxt = np.array(
        [x4[0] + dt * v * math.cos(th), x4[1] + dt * v * math.sin(th), v, th + dt * omega]
    )
    c0, c1 = np.array(core.centre_pose(x4, d)[:2]), np.array(core.centre_pose(nxt, d)[:2])
    vel = (c1 - c0) / dt
    body = PlanarTransform(0.0, 0.0, -th).rotate(*vel)
    lin, ang = core.twist_fields(v, omega, d)
    assert body == pytest.approx(lin[:2], abs=1e-5)
    assert ang == (0.0, 0.0, omega) and lin[2] == 0.0
    msg = core.fill_twist(NS(linear=NS(), angular=NS()), lin, ang)
    assert read_twist(msg) == (pytest.approx(v), pytest.approx(omega))


# --- state machine --------------------------------------------------------------------------


def fed_state(p: BridgeParams, now: float = 0.0) -> BridgeState:
    s = BridgeState()
    s, e1 = core.on_odometry(s, odom_msg(), now, p)
    s, e2 = core.on_human_pose(s, pose_msg(sec=12), now, p)
    s, e3 = core.on_human_pose(s, pose_msg(sec=12, nsec=100_000_000), now, p)
    assert e1 is e2 is e3 is None
    return s


def test_watchdog_fires_exactly_after_the_timeout():
    p = params(odom_timeout=0.3, human_timeout=0.5)
    assert core.watchdog(BridgeState(), 0.0, p) == (core.WAITING_ODOMETRY, 0.0)
    s = fed_state(p, now=100.0)
    assert core.watchdog(s, 100.3, p)[0] == core.OK
    status, age = core.watchdog(s, 100.3 + 1e-9, p)
    assert status == core.STALE_ODOMETRY and age == pytest.approx(0.3)
    s = s._replace(odom_rx=100.4)
    assert core.watchdog(s, 100.5, p)[0] == core.OK
    assert core.watchdog(s, 100.5 + 1e-9, p)[0] == core.STALE_HUMAN
    # without a human pose at all
    s2, _ = core.on_odometry(BridgeState(), odom_msg(), 0.0, p)
    assert core.watchdog(s2, 0.1, p)[0] == core.WAITING_HUMAN
    # cmd_vel mode also needs a fresh nominal
    pc = params(nominal="cmd_vel", nominal_timeout=0.2)
    s3 = fed_state(pc, 0.0)
    assert core.watchdog(s3, 0.1, pc)[0] == core.WAITING_NOMINAL
    s3, _ = core.on_nominal(s3, twist_msg(), 0.0, pc)
    assert core.watchdog(s3, 0.2, pc)[0] == core.OK
    assert core.watchdog(s3, 0.25, pc)[0] == core.STALE_NOMINAL


def test_bad_messages_are_dropped_counted_and_reported_once():
    p = params()
    s = fed_state(p)
    good = s
    first = []
    for msg in (
        odom_msg(x=float("nan")),
        odom_msg(x=float("nan")),
        odom_msg(frame="map"),
        odom_msg(x=float("nan")),
    ):
        s, err = core.on_odometry(s, msg, 1.0, p)
        first.append(None if err is None else err.kind)
    assert first == ["odometry:nonfinite", None, "odometry:frame", None]
    assert s.drops == {"odometry:nonfinite": 3, "odometry:frame": 1}
    assert s.odom == good.odom and s.odom_rx == good.odom_rx  # nothing else changed
    s, err = core.on_odometry(s, odom_msg(sec=11), 1.0, p)  # older than the last one
    assert err.kind == "odometry:order"
    s, err = core.on_human_pose(s, pose_msg(sec=12), 1.0, p)  # same stamp again
    assert err.kind == "human_pose:order"
    s, err = core.on_human_pose(s, object(), 1.0, p)
    assert err.kind == "human_pose:malformed"
    text = core.status_text(core.stop_output(core.STALE_HUMAN, 0.61), s.drops, s.fallbacks)
    assert text.startswith("stale_human age=0.610 dropped=")
    assert "odometry:nonfinite=3" in text and "human_pose:order=1" in text


def test_goal_in_odom_frame_is_moved_to_the_world_and_can_be_rejected():
    p = params(world_to_odom=(1.0, 0.0, math.pi / 2))
    s, err = core.on_goal(BridgeState(), pose_msg(x=1.0, y=0.0, frame="odom"), 0.0, p)
    assert err is None and s.goal == pytest.approx((1.0, 1.0))

    def reject(goal):
        raise ValueError("outside the corridor")

    s2, err = core.on_goal(s, pose_msg(frame="world"), 0.0, p, check=reject)
    assert err.kind == "goal:invalid" and s2.goal == s.goal


def test_step_with_an_injected_law():
    p = params(world_to_odom=(0.5, -0.2, 0.3), rate_hz=20.0)
    s = fed_state(p, now=0.0)
    calls = []

    def law(t, x8, cov, u_nom, goal):
        calls.append((t, x8.copy(), cov.copy(), u_nom, goal))
        return np.array([0.4, -0.3]), {
            "h": np.array([1.0, 2.0]),
            "status": np.int32(0),
            "u_nom": np.array([0.1, 0.0]),
        }

    s2, out = core.step(s, 0.1, p, law)
    ((t, x8, cov, u_nom, goal),) = calls
    assert u_nom is None and goal is None and t == pytest.approx(0.0)
    assert x8[:4] == pytest.approx(core.robot_state(s.odom, p.world_from_odom, p.axle_offset))
    assert x8[4:6] == pytest.approx([3.0, -1.0], abs=1e-6)  # KF on two identical fixes
    assert x8[6:] == pytest.approx([0.0, 0.0], abs=1e-9)
    np.testing.assert_array_equal(cov, s.human.cov)  # the track's covariance goes to the law
    v = x8[2]
    assert out.status == core.OK and out.qp_status == 0 and out.fallback == core.FALLBACK_NONE
    # first step: from the measured speed and zero yaw rate (slew 4 rad/s^2 * 0.05 s)
    assert out.v_cmd == pytest.approx(v + 0.4 * 0.05)
    assert out.omega_cmd == pytest.approx(-0.2)
    assert out.linear == pytest.approx((out.v_cmd, 0.11 * -0.2, 0.0))
    assert out.angular == pytest.approx((0.0, 0.0, -0.2))
    assert out.h.tolist() == [1.0, 2.0] and s2.ticks == 1
    assert (s2.v_ref, s2.omega_ref) == (out.v_cmd, out.omega_cmd)

    # the next step integrates from the target sent, not from the (unchanged) measured speed
    s3, out2 = core.step(s2, 0.15, p, law)
    assert out2.v_cmd == pytest.approx(out.v_cmd + 0.4 * 0.05)
    assert out2.omega_cmd == pytest.approx(-0.3)

    # stale input: zero velocity, the law is not called, the targets restart from the measured
    # speed on the next good step
    calls.clear()
    s4, out = core.step(s3, 10.0, p, law)
    assert calls == [] and out.status == core.STALE_ODOMETRY and out.linear == (0.0, 0.0, 0.0)
    assert out.qp_status == core.NO_QP and out.fallback == core.NO_QP
    assert (s4.v_ref, s4.omega_ref) == (None, None)
    s4 = s4._replace(odom_rx=10.0, human_rx=10.0)
    _, out = core.step(s4, 10.0, p, law)
    assert out.v_cmd == pytest.approx(v + 0.4 * 0.05) and out.omega_cmd == pytest.approx(-0.2)

    # a law that fails or returns NaN: zero velocity, status controller_error
    def bad(*a):
        raise RuntimeError("boom")

    seen = []
    for law_ in (
        bad,
        lambda *a: (np.array([np.nan, 0.0]), {}),
        lambda *a: ("x", {}),
        lambda *a: (np.zeros(2), {"toward": np.nan}),
    ):
        s5, out = core.step(s3, 0.1, p, law_, on_error=seen.append)
        assert out.status == core.CONTROLLER_ERROR and out.v_cmd == 0.0 and out.omega_cmd == 0.0
        assert s5.v_ref is None
    assert [type(e) for e in seen] == [RuntimeError]


def test_fallbacks_are_reported_and_counted():
    p = params()
    s = fed_state(p)
    replies = [(1, 1, 0.0), (0, 2, 1.0), (0, 2, 1.0), (2, 0, 0.0)]
    texts = []
    for qp, fb, toward in replies:

        def law(*a, qp=qp, fb=fb, toward=toward):
            return np.array([-0.1, 0.0]), {
                "status": np.int32(qp),
                "fallback": np.int32(fb),
                "toward": np.float32(toward),
            }

        s, out = core.step(s, 0.1, p, law)
        assert (out.qp_status, out.fallback, out.toward) == (qp, fb, toward)
        texts.append(core.status_text(out, s.drops, s.fallbacks))
    assert s.fallbacks == {"brake": 1, "guard": 2}
    assert texts == [
        "ok qp=infeasible fallback=brake fallbacks=brake=1,guard=0",
        "ok qp=solved fallback=guard fallbacks=brake=1,guard=1",
        "ok qp=solved fallback=guard fallbacks=brake=1,guard=2",
        "ok qp=inaccurate fallback=none fallbacks=brake=1,guard=2",
    ]
    stale = core.status_text(
        core.stop_output(core.STALE_HUMAN, 0.5), {"odometry:order": 2}, s.fallbacks
    )
    assert stale == "stale_human age=0.500 fallbacks=brake=1,guard=2 dropped=odometry:order=2"
    # the controller's codes are the core's
    from cbfkit_mj.hsr import controller as hc
    from cbfkit_mj.qp import INACCURATE, INFEASIBLE, SOLVED

    assert (hc.FALLBACK_NONE, hc.FALLBACK_BRAKE, hc.FALLBACK_GUARD) == (
        core.FALLBACK_NONE,
        core.FALLBACK_BRAKE,
        core.FALLBACK_GUARD,
    )
    assert (core.QP_NAMES[SOLVED], core.QP_NAMES[INFEASIBLE], core.QP_NAMES[INACCURATE]) == (
        "solved",
        "infeasible",
        "inaccurate",
    )


def test_cmd_vel_mode_passes_the_nominal_acceleration():
    p = params(nominal="cmd_vel", rate_hz=10.0)
    s = fed_state(p)
    s, _ = core.on_nominal(s, twist_msg(0.12, 0.1), 0.0, p)
    seen = {}

    def law(t, x8, cov, u_nom, goal):
        seen["u_nom"] = u_nom
        return u_nom, {}

    s, out = core.step(s, 0.05, p, law)
    assert seen["u_nom"] == pytest.approx([(0.12 - 0.1) / 0.1, 0.1])
    assert out.v_cmd == pytest.approx(0.12) and out.omega_cmd == pytest.approx(0.1)
    # later: the nominal acceleration is taken from the target sent (the measured speed lags)
    s, _ = core.on_nominal(s, twist_msg(0.14, 0.1), 0.0, p)
    _, out = core.step(s, 0.05, p, law)
    assert seen["u_nom"] == pytest.approx([(0.14 - 0.12) / 0.1, 0.1])
    assert out.v_cmd == pytest.approx(0.14)


# --- params ---------------------------------------------------------------------------------


def test_params_defaults_follow_the_hsr_interfaces():
    p = BridgeParams()
    assert p.topics == Topics()
    assert p.topics.cmd_vel == "/omni_base_controller/cmd_vel"
    assert p.topics.odometry == "/omni_base_controller/wheel_odom"
    assert p.topics.human_pose == "/vrpn_mocap/human/pose"
    assert p.topics.nominal_cmd_vel == "cmd_vel_nominal"
    assert p.rate_hz == 20.0 and p.dt == 0.05
    assert (p.odom_frame, p.base_frame) == ("odom", "base_footprint_wheel")
    assert p.topics.diag("status") == "cbf_safety_filter/status"
    assert p.controller is None
    assert not p.resolved


def test_params_files(tmp_path):
    y = tmp_path / "p.yaml"
    y.write_text(
        "cbf_safety_filter:\n  ros__parameters:\n    rate_hz: 30\n"
        "    controller: risk_cbf\n    yaw_accel_max: 2\n"
        "    world_to_odom: [1.0, 0.5, 0.1]\n    topics:\n      human_pose: /mocap/h\n"
    )
    p = load_params(y)
    assert p.rate_hz == 30.0 and p.world_to_odom == (1.0, 0.5, 0.1)
    assert p.controller == "risk_cbf" and p.yaw_accel_max == 2.0
    assert p.topics.human_pose == "/mocap/h" and p.topics.cmd_vel == Topics().cmd_vel
    t = tmp_path / "p.toml"
    t.write_text('trigger = "odometry"\nnominal = "cmd_vel"\n[topics]\ncmd_vel = "/cmd"\n')
    p = load_params(t)
    assert (p.trigger, p.nominal, p.topics.cmd_vel) == ("odometry", "cmd_vel", "/cmd")


@pytest.mark.parametrize(
    "data, match",
    [
        ({"rate": 20}, "unknown bridge parameter.*'rate'"),
        ({"rate_hz": -1.0}, "rate_hz must be > 0"),
        ({"trigger": "odom"}, "trigger must be one of"),
        (
            {"controller": "robust"},
            r"controller must be one of \('cbf', 'robust_cbf', 'risk_cbf', "
            r"'nominal'\), got 'robust'",
        ),
        ({"controller": 3}, "controller must be one of .* got 3"),
        ({"world_to_odom": [1.0, 2.0]}, "world_to_odom must be 3 finite numbers"),
        ({"topics": {"cmdvel": "/a"}}, "unknown topic parameter.*'cmdvel'"),
        ({"topics": {"cmd_vel": ""}}, "topics.cmd_vel must be a non-empty topic name"),
        ({"v_min": 0.3, "v_max": 0.2}, "v_min must be <= v_max"),
        ({"v_min": 0.05}, "v_min must be <= 0"),
        ({"v_max": -0.05}, "v_max must be >= 0"),
        ({"yaw_accel_max": 0.0}, "yaw_accel_max must be > 0"),
        ({"lateral_compensation": "yes"}, "lateral_compensation must be true or false"),
    ],
)
def test_params_errors_name_the_field(data, match):
    with pytest.raises(ValueError, match=match):
        params_from_mapping(data)


def test_params_file_errors(tmp_path):
    with pytest.raises(ValueError, match="cannot be read"):
        load_params(tmp_path / "missing.yaml")
    bad = tmp_path / "bad.toml"
    bad.write_text("rate_hz = [")
    with pytest.raises(ValueError, match="not valid"):
        load_params(bad)
    other = tmp_path / "p.json"
    other.write_text("{}")
    with pytest.raises(ValueError, match=r"\.toml, \.yaml or \.yml"):
        load_params(other)
    kind = tmp_path / "kind.toml"
    kind.write_text('controller = "lqr"\n')
    with pytest.raises(ValueError, match=r"kind\.toml.*controller must be one of .*'lqr'"):
        load_params(kind)


def test_resolve_from_the_scenario():
    from cbfkit_mj.hsr.scenario import Scenario

    sc = Scenario()
    p = resolve(BridgeParams(v_max=0.2), sc)
    assert p.resolved
    assert (p.v_min, p.v_max, p.omega_max) == (-0.2, 0.2, sc.robot.omega_max)
    assert p.yaw_accel_max == sc.robot.yaw_accel_max
    assert p.controller == sc.controller.kind
    assert p.human_position_std == sc.sensor.position_noise
    assert p.human_accel_noise == sc.estimator.accel_noise
    assert resolve(BridgeParams(controller="cbf"), sc).controller == "cbf"


def cli_parser_actions(command: str) -> list:
    from cbfkit_mj.cli import build_parser

    sub = next(a for a in build_parser()._actions if a.dest == "command")
    return sub.choices[command]._actions


def test_controller_kinds_and_the_command_line_override():
    from cbfkit_mj.cli.args import controller_choices
    from cbfkit_mj.hsr.scenario import CONTROLLER_KINDS, PLANNER_KINDS
    from cbfkit_mj.ros import cli
    from cbfkit_mj.ros.params import CONTROLLERS

    assert controller_choices() == CONTROLLER_KINDS
    # bridge --controller: every kind but the planner kinds (they plan in the batched lab)
    assert CONTROLLERS == tuple(k for k in CONTROLLER_KINDS if k not in PLANNER_KINDS)
    bridge = next(a for a in cli_parser_actions("bridge") if a.dest == "controller")
    assert tuple(bridge.choices) == CONTROLLERS
    p, sc = cli.load_inputs()
    assert p.controller == sc.controller.kind == "robust_cbf"  # the shipped scenario's
    assert p.dt == 0.05 and sc.simulation.dt == 0.01
    p, _ = cli.load_inputs(None, None, "risk_cbf")
    assert p.controller == "risk_cbf"
    with pytest.raises(ValueError, match="controller must be one of"):
        cli.load_inputs(None, None, "fast")


# --- the real controller --------------------------------------------------------------------


@pytest.fixture(scope="module")
def shipped():
    from cbfkit_mj.ros.cli import load_inputs

    return load_inputs()[1]


def test_safety_filter_cmd_vel_mode_equals_the_goal_controller_for_its_nominal(shipped):
    """The cmd_vel filter (external_nominal) fed the LQR's nominal gives exactly the goal
    controller's answer, for the scenario's kind and for cbf; one compile serves every call; a
    goal outside the corridor is rejected."""
    from cbfkit_mj.hsr.controller import make_controller

    cov = np.diag([0.03**2, 0.03**2, 0.1, 0.1])
    for kind in (None, "cbf"):
        goal_law = core.make_safety_filter(shipped, "goal", kind, dt=0.05)
        cmd_law = core.make_safety_filter(shipped, "cmd_vel", kind, dt=0.05)
        assert goal_law.kind == cmd_law.kind == (kind or shipped.controller.kind)
        assert goal_law.h_names[0] == "h_ff" and len(goal_law.h_names) == 6
        ref = make_controller(shipped, kind, dt=0.05)
        for x8 in (
            [1.0, 0.0, 0.15, 0.1, 2.4, 0.25, 0.0, 0.0],
            [2.0, 0.3, 0.2, -0.2, 2.9, 0.0, -0.3, 0.1],
            [2.0, 0.3, 0.0, 0.0, 2.5, 0.3, 0.0, 0.0],
        ):
            x8 = np.array(x8)
            u, data = goal_law.law(0.0, x8, cov, None, None)
            u_ref, data_ref = ref(np.float32(0.0), x8.astype(np.float32), cov.astype(np.float32))
            np.testing.assert_allclose(u, np.asarray(u_ref), atol=1e-6)
            assert int(data["fallback"]) == int(data_ref["fallback"])
            u2, data2 = cmd_law.law(0.0, x8, cov, data["u_nom"], None)
            np.testing.assert_allclose(u2, u, atol=1e-6)
            np.testing.assert_allclose(data2["h"], data["h"], atol=1e-6)
            assert int(data2["status"]) == int(data["status"])
            assert int(data2["fallback"]) == int(data["fallback"])
            assert set(data) >= {"u_nom", "h", "status", "tube", "toward", "fallback"}
        assert goal_law.traces() == cmd_law.traces() == 1  # no recompiles per message
    with pytest.raises(ValueError):
        goal_law.check_goal(np.array([100.0, 0.0]))
    goal_law.check_goal(np.array([4.0, 0.5]))
    with pytest.raises(ValueError, match="controller must be one of"):
        core.make_safety_filter(shipped, "goal", "lqr")
    with pytest.raises(ValueError, match="needs a nominal"):
        cmd_law.law(0.0, np.zeros(8), cov, None, None)


GUARD_KINDS = ("cbf", "robust_cbf", "risk_cbf")


@pytest.mark.parametrize("nominal", ["goal", "cmd_vel"])
@pytest.mark.parametrize("kind", GUARD_KINDS)
def test_a_person_inside_the_safe_distance_is_never_approached(shipped, kind, nominal):
    """Many random poses with a static person inside the safe distance R (centre distance): a
    base at rest is never commanded toward the person (ahead: v_cmd <= 0, behind: v_cmd >= 0),
    a moving one never faster toward them, whatever the nominal asks (cmd_vel: full speed at
    the person) and whatever the last speed target was, over a few consecutive steps."""
    sc = shipped
    p = resolve(BridgeParams(nominal=nominal, controller=kind, rate_hz=100.0), sc)
    safety = core.make_safety_filter(sc, nominal, kind, dt=p.dt)
    filt = HumanFilter(p.human_position_std, p.human_accel_noise, p.human_velocity_std)
    R, d = sc.safe_distance, p.axle_offset
    assert R == pytest.approx(0.565)
    rng = np.random.default_rng(GUARD_KINDS.index(kind))
    seen = {core.FALLBACK_NONE: 0, core.FALLBACK_BRAKE: 0, core.FALLBACK_GUARD: 0}
    for i in range(48):
        th = rng.uniform(-math.pi, math.pi)
        centre = rng.uniform([0.0, -0.6], [5.0, 0.6])
        ahead = i % 2 == 0
        bearing = rng.uniform(-1.3, 1.3) + (0.0 if ahead else math.pi)
        dist = rng.uniform(0.05, R - 0.02)
        human = centre + dist * np.array([math.cos(th + bearing), math.sin(th + bearing)])
        v = 0.0 if i % 4 < 2 else rng.uniform(-p.v_max, p.v_max)
        odom = core.OdomSample(0.0, centre[0], centre[1], th, v, 0.0)
        track = None
        for k in range(int(rng.integers(1, 30))):
            track = update_human_track(track, 0.01 * k, *human, filt)
        v_nom = p.v_max if ahead else -p.v_max
        # the last targets sent: none (first step) or anything (a base held back, or pushed)
        refs = (
            (None, None) if i % 3 == 0 else (rng.uniform(-p.v_max, p.v_max), rng.uniform(-1.0, 1.0))
        )
        s = BridgeState(
            odom=odom,
            odom_rx=0.0,
            first_stamp=0.0,
            human=track,
            human_rx=0.0,
            nominal=(v_nom, rng.uniform(-1, 1)),
            nominal_rx=0.0,
            v_ref=refs[0],
            omega_ref=refs[1],
        )
        for _ in range(3):
            s, out = core.step(s, 0.0, p, safety.law)
            assert out.status == core.OK, out
            assert out.toward == (1.0 if ahead else -1.0)
            seen[out.fallback] += 1
            if ahead:
                assert out.linear[0] <= max(v, 0.0) + 1e-6, (i, v, out)
                if v == 0.0:
                    assert out.linear[0] <= 0.0, (i, out)
            else:
                assert out.linear[0] >= min(v, 0.0) - 1e-6, (i, v, out)
                if v == 0.0:
                    assert out.linear[0] >= 0.0, (i, out)
        x4 = core.robot_state(odom, p.world_from_odom, d)
        assert np.linalg.norm(core.centre_pose(x4, d)[:2] - human) < R
    assert (
        seen[core.FALLBACK_NONE] + seen[core.FALLBACK_BRAKE] + seen[core.FALLBACK_GUARD] == 3 * 48
    )
    assert safety.traces() == 1


def test_the_simulated_robot_refuses_a_person_that_waits_for_robots():
    """Its person walks the drawn path; one that waits (``stops_for_robots``) is the closed
    loop's, so the scenario is refused before any transport is touched."""
    from cbfkit_mj.hsr.scenario import Scenario, replace
    from cbfkit_mj.ros.sim_robot import SimRobot

    waits = replace(Scenario(), human={"stops_for_robots": True})
    with pytest.raises(ValueError, match="stops_for_robots"):
        SimRobot(None, None, waits)

"""The ``mppi_cbf`` controller kind: MPPI plans the nominal input, the robust CBF-QP filters it."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cbfkit_mj.hsr import planner as HP
from cbfkit_mj.hsr.closed_loop import simulate, trial_keys
from cbfkit_mj.hsr.controller import make_controller
from cbfkit_mj.hsr.scenario import Scenario, ScenarioError, parse_scenario, replace

SHORT = replace(
    Scenario(),
    simulation={"duration": 16.0},
    goal={"position": [2.2, 0.0]},
    human={"crossing_time": [3.0, 6.0], "speed": [0.3, 0.6]},
)


def test_planner_replans_every_n_steps_and_holds_between():
    """``planned_nominal``: a new input at ``k = 0, N, 2N``, the held one in between."""
    sc = SHORT
    planner = HP.hsr_planner(sc)
    n = planner.replan_every
    x8 = jnp.array([0.0, 0.0, 0.0, 0.0, 5.0, 1.0, 0.0, 0.0], jnp.float32)
    carry = HP.planner_carry(planner, jnp.float32)
    key = jax.random.key(0)
    step = jax.jit(
        lambda c, k: HP.planned_nominal(planner, c, k, k * 0.01, x8, HP.planner_key(key, k))
    )
    held = []
    for k in range(2 * n + 1):
        carry, u = step(carry, jnp.int32(k))
        held.append(np.asarray(u))
    held = np.array(held)
    np.testing.assert_array_equal(held[1:n], np.repeat(held[:1], n - 1, axis=0))
    np.testing.assert_array_equal(held[n + 1 : 2 * n], np.repeat(held[n : n + 1], n - 1, axis=0))
    # from rest, facing the goal, the person far away: the plan accelerates toward the goal
    assert held[0][0] > 0.1 and not np.array_equal(held[n], held[0])


def test_planner_cost_prefers_the_goal_and_penalises_the_barrier():
    """The trajectory cost: lower for a rollout that ends nearer the goal; a rollout through
    the person (``h_ff < 0``) pays the barrier term."""
    sc = SHORT
    cost = HP.hsr_cost(sc)
    h = sc.planner.horizon
    us = jnp.zeros((h, 2))

    def line(x_end: float, human_x: float) -> jnp.ndarray:
        xs = jnp.linspace(0.0, x_end, h + 1)
        z = jnp.zeros_like(xs)
        return jnp.stack([xs, z, z + 0.2, z, z + human_x, z, z, z], axis=1)

    far = 9.0
    assert float(cost(0.0, line(1.5, far), us)) < float(cost(0.0, line(0.5, far), us))
    near = float(cost(0.0, line(1.5, 1.0), us))
    assert near > float(cost(0.0, line(1.5, far), us)) + sc.planner.barrier_weight * 1e-3


def test_mppi_cbf_keeps_the_safe_set_on_the_true_state():
    """Eight crossing trials of the short scenario (unicycle plant): no trial comes closer than
    R on the true state, none collides, and the robots reach the goal."""
    roll = simulate(SHORT, trial_keys(0, 8), "unicycle", "mppi_cbf", record=False)
    m = roll.metrics
    assert int(np.sum(m.safe_set_violation)) == 0
    assert not np.any(m.collision)
    assert np.all(m.min_distance >= SHORT.safe_distance - 1e-4)
    assert np.mean(np.isfinite(m.time_to_goal)) >= 0.75


def test_planner_kinds_need_the_external_nominal_and_a_consistent_plan_step():
    with pytest.raises(ValueError, match="external_nominal"):
        make_controller(SHORT, "mppi_cbf")
    ctrl = make_controller(SHORT, "mppi_cbf", external_nominal=True)
    u, data = ctrl(0.0, jnp.zeros(8), jnp.zeros((4, 4)), jnp.array([0.1, 0.0]))
    assert data["u_nom"].tolist() == pytest.approx([0.1, 0.0])
    with pytest.raises(ScenarioError, match="planner.dt"):
        parse_scenario({"planner": {"dt": 0.05}})  # the plan step is replan_every steps
    assert HP.plan_step(SHORT) == pytest.approx(10 * SHORT.simulation.dt)
    with pytest.raises(ScenarioError, match="planner.samples"):
        parse_scenario({"planner": {"samples": 0}})


def test_bridge_rejects_the_planner_kind_by_name():
    from cbfkit_mj.ros.control import make_safety_filter

    with pytest.raises(ValueError, match="mppi_cbf"):
        make_safety_filter(SHORT, kind="mppi_cbf")

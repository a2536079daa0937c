"""The Gymnasium environments of ``cbfkit_mj.gym``: the API checker, seeding, the CBF-QP safety
filter on the true state (against adversarial policies that break safety without it), the
filter's report, the vector environments and the registered ids."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

gymnasium = pytest.importorskip("gymnasium")

from gymnasium.utils.env_checker import check_env  # noqa: E402

import cbfkit_mj.gym as cg  # noqa: E402
from cbfkit_mj.gym import reach_avoid  # noqa: E402
from cbfkit_mj.gym.hsr_trial import filter_function as hsr_filter_function  # noqa: E402
from cbfkit_mj.hsr.scenario import load_scenario, replace  # noqa: E402
from cbfkit_mj.hsr.trial_loop import trial_init, trial_keys  # noqa: E402
from cbfkit_mj.qp import SOLVED  # noqa: E402

# A 2 s trial with a (nearly) static human 0.95 m ahead of the robot's centre, on its path: at
# full speed the base covers ~0.4 m and breaks the safe distance R = 0.565 m.
STATIC_AHEAD = replace(
    load_scenario("hsr_corridor"),
    simulation={"duration": 2.0},
    human={
        "speed": [0.01, 0.01],
        "crossing_time": [4.0, 4.0],
        "aim_offset": [0.0, 0.0],
        "approach_angle": [0.0, 0.0],
    },
)


@pytest.fixture(autouse=True)
def _quiet_checker():
    """The checker's advice (unnormalised action boxes, wrapped envs) is not a failure."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*WARN.*")
        yield


def _toward_obstacle(obs: np.ndarray, config: reach_avoid.ReachAvoidConfig) -> np.ndarray:
    """Full throttle, steering at the obstacle's centre."""
    cx, cy = config.obstacle_center
    err = np.arctan2(cy - obs[1], cx - obs[0]) - obs[3]
    err = np.arctan2(np.sin(err), np.cos(err))
    return np.array([1.0, np.clip(5.0 * err, -np.pi, np.pi)], np.float32)


def _toward_human(obs: np.ndarray) -> np.ndarray:
    """Full throttle, steering the base at the human *estimate* of the observation."""
    err = np.arctan2(obs[5] - obs[1], obs[4] - obs[0]) - obs[3]
    err = np.arctan2(np.sin(err), np.cos(err))
    return np.array([0.5, np.clip(2.0 * err, -1.0, 1.0)], np.float32)


def _rollout(env, policy, steps: int, seed: int = 0) -> tuple[list, list]:
    obs, info = env.reset(seed=seed)
    observations, infos = [obs], [info]
    for _ in range(steps):
        obs, _, terminated, truncated, info = env.step(policy(obs))
        observations.append(obs)
        infos.append(info)
        if terminated or truncated:
            break
    return observations, infos


# --- the API checker ---------------------------------------------------------------------------


def test_check_env_reach_avoid_raw_and_filtered():
    check_env(cg.ReachAvoidUnicycleEnv(max_steps=50))
    check_env(cg.SafetyFilter(cg.ReachAvoidUnicycleEnv(max_steps=50)))
    check_env(gymnasium.make(cg.SAFE_REACH_AVOID_ID, max_steps=50))


def test_check_env_hsr_raw_and_filtered():
    check_env(cg.HSRCorridorEnv(STATIC_AHEAD))
    check_env(cg.SafetyFilter(cg.HSRCorridorEnv(STATIC_AHEAD)))


# --- seeding -----------------------------------------------------------------------------------


def test_same_seed_same_episode_reach_avoid():
    def run(seed: int) -> np.ndarray:
        env = cg.SafetyFilter(cg.ReachAvoidUnicycleEnv(max_steps=30))
        rng = np.random.default_rng(1)
        obs, _ = _rollout(env, lambda o: rng.uniform(-1, 1, 2).astype(np.float32), 30, seed)
        return np.stack(obs)

    a, b, c = run(7), run(7), run(8)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a[0], c[0])


def test_same_seed_same_episode_hsr_and_episodes_are_trials():
    env = cg.HSRCorridorEnv(STATIC_AHEAD)
    rng = np.random.default_rng(0)
    actions = rng.uniform(-0.5, 0.5, (15, 2)).astype(np.float32)
    runs = []
    for _ in range(2):
        obs, _ = env.reset(seed=3)
        runs.append([obs] + [env.step(u)[0] for u in actions])
    np.testing.assert_array_equal(np.stack(runs[0]), np.stack(runs[1]))
    # episode j after reset(seed=s) is trial j of a closed-loop run with seed s
    env.reset(seed=3)
    obs1, _ = env.reset()
    init = trial_init(trial_keys(3, 2)[1], STATIC_AHEAD)
    np.testing.assert_allclose(obs1[:4], np.asarray(init.robot0)[0], atol=1e-5)  # robot 0
    # the observation holds the estimate, never the true human
    est, truth = obs1[4:6], env.human
    assert 0 < np.linalg.norm(est - truth) < 0.2


# --- the filter keeps the true state safe --------------------------------------------------------


def test_filter_keeps_the_unicycle_out_of_the_obstacle():
    config = reach_avoid.ReachAvoidConfig(max_steps=500)
    raw = cg.ReachAvoidUnicycleEnv(config)
    safe = cg.SafetyFilter(cg.ReachAvoidUnicycleEnv(config))
    _, raw_infos = _rollout(raw, lambda o: _toward_obstacle(o, config), 500)
    _, safe_infos = _rollout(safe, lambda o: _toward_obstacle(o, config), 500)
    raw_h = np.stack([i["barriers"] for i in raw_infos])
    safe_h = np.stack([i["barriers"] for i in safe_infos])
    assert raw_h[:, 0].min() < -0.1 and any(i["unsafe"] for i in raw_infos)  # it crashes
    assert len(safe_infos) == 501  # a whole episode
    assert safe_h[:, 0].min() >= 0.0  # never inside the obstacle
    assert safe_h[:, 1].min() >= -1e-4  # the speed limit, to the step's rounding
    status = np.array([i["qp_status"] for i in safe_infos[1:]])
    assert np.all(status == SOLVED)
    # a random policy under the filter stays out too
    rng = np.random.default_rng(2)
    lim = np.asarray(config.control_limits, np.float32)
    _, rnd = _rollout(safe, lambda o: rng.uniform(-lim, lim).astype(np.float32), 300, seed=1)
    assert min(i["barriers"][0] for i in rnd) >= 0.0


def test_filter_keeps_the_hsr_out_of_the_safe_distance():
    raw = cg.HSRCorridorEnv(STATIC_AHEAD)
    safe = cg.SafetyFilter(cg.HSRCorridorEnv(STATIC_AHEAD))
    _, raw_infos = _rollout(raw, _toward_human, 400)
    _, safe_infos = _rollout(safe, _toward_human, 400)
    assert len(raw_infos) == len(safe_infos) == STATIC_AHEAD.simulation.num_steps + 1
    assert any(i["unsafe"] for i in raw_infos)  # unfiltered, it breaks R on the true state
    assert min(i["distance"] for i in raw_infos) < STATIC_AHEAD.safe_distance
    assert not any(i["unsafe"] for i in safe_infos)
    assert min(i["distance"] for i in safe_infos) >= STATIC_AHEAD.safe_distance
    assert max(i["filter_change"] for i in safe_infos[1:]) > 0.1
    # one compiled filter for every step and every environment of this scenario and kind
    assert hsr_filter_function(STATIC_AHEAD, safe.unwrapped.kind, False)._cache_size() == 1


# --- the filter's report -------------------------------------------------------------------------


def test_filter_change_is_zero_for_a_safe_action_and_positive_otherwise():
    env = cg.SafetyFilter(cg.ReachAvoidUnicycleEnv(max_steps=400))
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.zeros(2, np.float32))  # at rest, 1 m from the obstacle
    assert info["filter_change"] == pytest.approx(0.0, abs=1e-6)
    np.testing.assert_allclose(info["filtered_action"], info["raw_action"], atol=1e-6)
    assert info["qp_status"] == SOLVED
    assert info["qp_barriers"].shape == (2,) and np.all(info["qp_barriers"] > 0)
    config = env.unwrapped.config
    changes = []
    obs = env.unwrapped.filter_context()[1]
    for _ in range(300):
        obs, _, _, _, info = env.step(_toward_obstacle(obs, config))
        changes.append(info["filter_change"])
        want = np.linalg.norm(info["filtered_action"] - info["raw_action"])
        assert info["filter_change"] == pytest.approx(want, abs=1e-6)
    assert max(changes) > 0.1
    assert reach_avoid.filter_function(config)._cache_size() == 1


# --- vector environments -------------------------------------------------------------------------


def test_vector_unicycle_equals_single_envs_with_autoreset():
    n, steps, seed = 3, 8, 11
    vec = cg.ReachAvoidUnicycleVectorEnv(n, safety_filter=True, max_steps=5)
    singles = [cg.SafetyFilter(cg.ReachAvoidUnicycleEnv(max_steps=5)) for _ in range(n)]
    assert vec.metadata["autoreset_mode"] == gymnasium.vector.AutoresetMode.NEXT_STEP
    obs, info = vec.reset(seed=seed)
    single_obs = [e.reset(seed=seed + i)[0] for i, e in enumerate(singles)]
    np.testing.assert_allclose(obs, np.stack(single_obs), atol=1e-6)
    rng = np.random.default_rng(5)
    done = np.zeros(n, bool)
    for _ in range(steps):
        actions = rng.uniform(-1, 1, (n, 2)).astype(np.float32)
        obs, reward, term, trunc, info = vec.step(actions)
        for i, env in enumerate(singles):
            if done[i]:  # next-step autoreset: the action is ignored
                o, _ = env.reset()
                r, te, tr, inf = 0.0, False, False, None
            else:
                o, r, te, tr, inf = env.step(actions[i])
            np.testing.assert_allclose(obs[i], o, rtol=1e-5, atol=1e-5)
            assert reward[i] == pytest.approx(r, rel=1e-4, abs=1e-4)
            assert (term[i], trunc[i]) == (te, tr)
            assert info["_filter_change"][i] == (inf is not None)
            if inf is not None:
                np.testing.assert_allclose(info["barriers"][i], inf["barriers"], atol=1e-4)
                assert info["filter_change"][i] == pytest.approx(inf["filter_change"], abs=1e-5)
                assert info["qp_status"][i] == inf["qp_status"]
            done[i] = te or tr
    assert vec.observation_space.shape == (n, 4) and vec.action_space.shape == (n, 2)


def test_vector_hsr_steps_trials_through_one_batched_plant():
    n = 2
    vec = cg.HSRCorridorVectorEnv(n, STATIC_AHEAD, safety_filter=True, nthread=1)
    single = cg.SafetyFilter(cg.HSRCorridorEnv(STATIC_AHEAD))
    obs, _ = vec.reset(seed=4)
    o1, _ = single.reset(seed=5)  # sub-environment 1 is seeded with 4 + 1
    np.testing.assert_allclose(obs[1], o1, atol=1e-5)
    for _ in range(5):
        actions = np.stack([_toward_human(o) for o in obs])
        obs, reward, term, trunc, info = vec.step(actions)
        o1, r1, _, _, i1 = single.step(actions[1])
        np.testing.assert_allclose(obs[1], o1, atol=1e-4)
        assert info["distance"][1] == pytest.approx(i1["distance"], abs=1e-4)
        assert info["qp_status"][1] == i1["qp_status"]
    assert obs.shape == (n, 8) and info["qp_barriers"].shape == (n, 6)
    assert np.all(info["_distance"]) and not term.any() and not trunc.any()


# --- registration and arguments -------------------------------------------------------------------


def test_registered_ids_make_envs_and_vector_envs():
    assert set(cg.ENV_IDS) <= set(gymnasium.registry)
    env = gymnasium.make(cg.REACH_AVOID_ID, max_steps=10)
    assert isinstance(env.unwrapped, cg.ReachAvoidUnicycleEnv)
    hsr = gymnasium.make(cg.SAFE_HSR_CORRIDOR_ID, scenario=STATIC_AHEAD, plant="unicycle")
    assert isinstance(hsr.unwrapped, cg.HSRCorridorEnv)
    vec = gymnasium.make_vec(cg.SAFE_REACH_AVOID_ID, num_envs=2, max_steps=10)
    assert isinstance(vec, cg.ReachAvoidUnicycleVectorEnv) and vec.num_envs == 2
    assert cg.register_envs() == cg.ENV_IDS  # idempotent


def test_bad_arguments_name_the_field_and_value():
    with pytest.raises(ValueError, match="dt"):
        cg.ReachAvoidUnicycleEnv(dt=-0.01)
    with pytest.raises(ValueError, match="unknown ReachAvoidConfig fields"):
        cg.ReachAvoidUnicycleEnv(speed=3.0)
    with pytest.raises(ValueError, match="obstacle_radius"):
        reach_avoid.ReachAvoidConfig(obstacle_radius=0.0)
    with pytest.raises(ValueError, match="plant"):
        cg.HSRCorridorEnv(STATIC_AHEAD, plant="bullet")
    with pytest.raises(ValueError, match="kind"):
        cg.HSRCorridorEnv(STATIC_AHEAD, plant="unicycle", kind="magic")
    waits = replace(STATIC_AHEAD, human={"model": "careless", "stops_for_robots": True})
    with pytest.raises(ValueError, match="stops_for_robots"):
        cg.HSRCorridorEnv(waits, plant="unicycle")
    env = cg.ReachAvoidUnicycleEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action must have shape"):
        env.step(np.zeros(3, np.float32))
    with pytest.raises(ValueError, match="seed"):
        cg.ReachAvoidUnicycleVectorEnv(2).reset(seed=[1])
    with pytest.raises(ValueError, match="safety-filter protocol"):
        cg.SafetyFilter(gymnasium.make("CartPole-v1"))

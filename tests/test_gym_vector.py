"""The native vector env (``vectorization_mode="vector_entry_point"``): the same episodes as
Gymnasium's ``SyncVectorEnv`` of the single env, bit for bit, through autoresets in both of
Gymnasium 1.x's modes and with per-env randomisation; Gymnasium's conformance of spaces and
metadata; the guard in front of every rig."""

import warnings

import gymnasium
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

import ftsmc.envs.gym_env as gym_env
from ftsmc.envs.gym_vector import CartPoleVectorEnv
from ftsmc.envs.safety import PlantStoppedError, UnsafeCommandError
from ftsmc.errors import ConfigError

#: Dynamics drawn per sub-env.
DYNAMICS = {"cart_mass_scale": {"uniform": [0.8, 1.2]},
            "pole_length_scale": {"uniform": [0.9, 1.1]},
            "force_limit_n": {"uniform": [16.0, 24.0]}, "theta0": {"uniform": [2.8, 3.5]}}
#: Dynamics, sensors and disturbances drawn per sub-env: each restarted rig's measurement chain
#: (noise stream, encoders, velocity estimate, delay line of its own depth) and disturbance
#: clock start afresh while the others go on.
EVERYTHING = {**DYNAMICS,
              "theta_noise_std_rad": {"uniform": [0.0, 0.003]},
              "x_noise_std_m": {"uniform": [0.0, 0.001]},
              "pole_counts_per_rev": {"choice": [1024, 4096]},
              "velocity_from_counts": {"choice": [True, False]},
              "measurement_delay_steps": {"integers": [0, 3]},
              "disturbance": {"family": ["none", "square", "triangle", "noise", "step"],
                              "amplitude": {"uniform": [0.0, 1.0]}},
              "disturbance_cart_force_n": {"choice": [0.0, 0.5]}}


def _pair(n, mode=AutoresetMode.NEXT_STEP, **options):
    native = gymnasium.make_vec(gym_env.SWINGUP_ID, num_envs=n,
                                vectorization_mode="vector_entry_point",
                                autoreset_mode=mode.value, **options)
    sync = gymnasium.make_vec(gym_env.SWINGUP_ID, num_envs=n, vectorization_mode="sync",
                              vector_kwargs={"autoreset_mode": mode}, **options)
    return native, sync


def _steps_equal(native, sync, n: int, steps: int, seed: int, info: tuple[str, ...]) -> int:
    """``steps`` random unit actions through both envs: observations, flags and the ``info``
    entries bit for bit, rewards to 1e-15; returns how many episodes ended."""
    rng = np.random.default_rng(seed)
    ended = 0
    for _ in range(steps):
        action = rng.uniform(-1.0, 1.0, size=(n, 1))
        x, y = native.step(action), sync.step(action)
        assert np.array_equal(x[0], y[0])
        assert np.allclose(x[1], y[1], rtol=0.0, atol=1e-15)
        assert np.array_equal(x[2], y[2]) and np.array_equal(x[3], y[3])
        for name in info:
            assert np.array_equal(x[4][name], y[4][name]), name
        ended += int((x[2] | x[3]).sum())
    return ended


def test_make_vec_gives_a_conforming_native_vector_env():
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        env = gymnasium.make_vec(gym_env.SWINGUP_ID, num_envs=8,
                                 vectorization_mode="vector_entry_point")
    assert not caught, [str(w.message) for w in caught]
    assert isinstance(env, CartPoleVectorEnv) and isinstance(env, gymnasium.vector.VectorEnv)
    assert env.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    single = gymnasium.make(gym_env.SWINGUP_ID)
    assert env.single_observation_space == single.observation_space
    assert env.single_action_space == single.action_space
    assert env.observation_space == batch_space(single.observation_space, 8)
    assert env.action_space == batch_space(single.action_space, 8)
    obs, info = env.reset(seed=0)
    assert env.observation_space.contains(obs) and info["time_s"].shape == (8,)
    assert info["_time_s"].all()
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    assert env.observation_space.contains(obs)
    assert reward.shape == terminated.shape == truncated.shape == (8,)
    assert reward.dtype == np.float64 and terminated.dtype == truncated.dtype == np.bool_
    assert np.all(info["time_s"] == 0.02)
    # The spec's 500 steps reach the batch: every rig's run ends after 10 s.
    assert {e.max_steps for e in env.batch.envs} == {500}


@pytest.mark.parametrize("options", [
    {}, {"randomize": DYNAMICS}, {"randomize": EVERYTHING},
    {"imperfections": "sensors", "plant_options": {"disturbance": "paper-pendulum"}}],
    ids=["plain", "randomized", "randomized-sensors-disturbances", "imperfect-reseeded"])
def test_next_step_autoreset_equals_sync_vector_env_bit_for_bit(options):
    native, sync = _pair(4, **options)
    a, b = native.reset(seed=7), sync.reset(seed=7)
    assert np.array_equal(a[0], b[0])
    rng = np.random.default_rng(1)
    ended = {"terminated": 0, "truncated": 0}
    restarted = 0
    previous = np.zeros(4, dtype=bool)
    for _ in range(700):
        action = rng.uniform(-1.0, 1.0, size=(4, 1))
        x, y = native.step(action), sync.step(action)
        for ours, theirs in zip(x[:4], y[:4], strict=True):
            assert np.allclose(ours, theirs, rtol=0.0, atol=1e-15)
        assert np.array_equal(x[0], y[0]) and np.array_equal(x[2], y[2])
        assert np.array_equal(x[3], y[3])
        assert np.array_equal(x[4]["theta_rad"], y[4]["theta_rad"])
        # The step after an episode ended is that sub-env's reset: reward 0, no flag, t = 0.
        if previous.any():
            restarted += int(previous.sum())
            assert np.all(x[1][previous] == 0.0) and not (x[2] | x[3])[previous].any()
            assert np.all(x[4]["time_s"][previous] == 0.0)
        previous = x[2] | x[3]
        ended["terminated"] += int(x[2].sum())
        ended["truncated"] += int(x[3].sum())
    # Random unit actions push most carts past the rail; a few last the 500 steps.
    assert ended["terminated"] > 20 and restarted > 20, ended
    if options:  # the restarted rigs' sensors and disturbances were the batch's own
        assert native.batch.sensors.plain == (options.get("randomize") is DYNAMICS)


@pytest.mark.parametrize("observation", ["raw", "wrapped", "sincos"])
def test_every_observation_layout_at_1khz_equals_sync_vector_env(observation):
    """The vector env writes the observations itself (no per-step stack of columns) and reads
    the stop reasons only when a run ended: the same arrays as ``CartPoleEnv``'s, at the 1 kHz
    rate the throughput benchmark steps, through safety stops and their autoresets."""
    native, sync = _pair(3, control_hz=1000.0, observation=observation, duration_s=0.3)
    a, b = native.reset(seed=3), sync.reset(seed=3)
    assert np.array_equal(a[0], b[0]) and a[0].shape == (3, 5 if observation == "sincos" else 4)
    ended = _steps_equal(native, sync, 3, 900, seed=4, info=("theta_rad", "time_s", "force_n"))
    # 0.3 s episodes: every rig ends (and restarts) at least twice in 900 steps.
    assert ended >= 6, ended


@pytest.mark.parametrize("randomize", [DYNAMICS, EVERYTHING], ids=["dynamics", "everything"])
def test_same_step_autoreset_equals_sync_vector_env_with_the_final_observations(randomize):
    native, sync = _pair(3, AutoresetMode.SAME_STEP, randomize=randomize)
    assert np.array_equal(native.reset(seed=2)[0], sync.reset(seed=2)[0])
    rng = np.random.default_rng(0)
    done_events = 0
    for _ in range(400):
        action = rng.uniform(-1.0, 1.0, size=(3, 1))
        x, y = native.step(action), sync.step(action)
        assert np.array_equal(x[0], y[0]) and np.array_equal(x[2], y[2])
        assert np.array_equal(x[3], y[3])
        assert np.allclose(x[1], y[1], rtol=0.0, atol=1e-15)
        done = x[2] | x[3]
        for i in np.flatnonzero(done):
            done_events += 1
            assert np.array_equal(x[4]["final_obs"][i], y[4]["final_obs"][i])
            assert x[4]["_final_obs"][i] and x[4]["time_s"][i] == 0.0
    assert done_events > 10


def test_each_sub_env_draws_its_own_dynamics_reproducibly():
    env = CartPoleVectorEnv(num_envs=4, task="swingup", randomize=DYNAMICS,
                            **gym_env.RL_DEFAULTS)
    env.reset(seed=11)
    masses = [e.params.cart_mass_kg for e in env.batch.envs]
    limits = env.batch.guard.force_limit_n.copy()
    assert len(set(masses)) == 4 and np.all((16.0 <= limits) & (limits <= 24.0))
    # Sub-env i is CartPoleEnv seeded with 11 + i: the same draws.
    for i in range(4):
        single = gym_env.CartPoleEnv(randomize=DYNAMICS, **gym_env.RL_DEFAULTS)
        _, info = single.reset(seed=11 + i)
        assert single.plant.params.cart_mass_kg == masses[i]
        assert info["randomized"]["force_limit_n"] == limits[i]
    env.reset(seed=11)
    assert [e.params.cart_mass_kg for e in env.batch.envs] == masses


def test_the_guard_clamps_and_refuses_for_every_rig():
    env = CartPoleVectorEnv(num_envs=3, **gym_env.RL_DEFAULTS)
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([[5.0], [-5.0], [0.5]]))
    # Unit actions 5 and -5 are 100 N requests: the guard sends 20 N (its counters say so).
    assert np.allclose(info["force_n"], [20.0, -20.0, 10.0], rtol=0, atol=1e-12)
    assert env.batch.counters["clamped"].tolist() == [1, 1, 0]
    with pytest.raises(UnsafeCommandError, match="sub-env 1: action nan"):
        env.step(np.array([[0.0], [np.nan], [0.0]]))
    with pytest.raises(PlantStoppedError, match="call reset"):
        env.step(np.zeros((3, 1)))
    env.reset()
    with pytest.raises(UnsafeCommandError, match="refused by the safety guard"):
        env.step(np.array([[True], [False], [True]]))
    with pytest.raises(PlantStoppedError):
        env.step(np.zeros((3, 1)))


@pytest.mark.parametrize("options, name", [
    ({"num_envs": 0}, "num_envs"),
    ({"autoreset_mode": "Disabled"}, "autoreset_mode"),
    ({"randomize": {"theta_noise_std_rad": {"uniform": [0, -0.01]}}},
     "parameters.theta_noise_std_rad.uniform"),
    ({"render_mode": "rgb_array"}, "render_mode"),
    ({"backend": "hardware"}, "backend"),
    ({"max_episode_steps": 0}, "max_episode_steps"),
])
def test_bad_vector_options_name_the_option(options, name):
    with pytest.raises(ConfigError) as info:
        CartPoleVectorEnv(**{"num_envs": 2, **gym_env.RL_DEFAULTS, **options})
    assert info.value.parameter == name


def test_throughput_bench_reports_mujocos_share_and_the_bound_it_sets():
    """The benchmark's "bound" is the ratio with the native env's time outside MuJoCo at zero:
    never below the measured ratio, and the share is a fraction of a wall time."""
    from ftsmc.bench.gym_vector import gym_vector_throughput

    (row,) = gym_vector_throughput([4], [1000.0], rounds=1, min_s=0.05, nthread=1)
    assert 0.0 < row["physics_share"] <= 1.0
    assert row["ratio"] == row["native_steps_per_s"] / row["sync_steps_per_s"]
    assert row["physics_bound_ratio"] >= row["ratio"]


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP],
                         ids=["next-step", "same-step"])
def test_restarted_sensors_and_disturbances_at_1khz_equal_sync_vector_env(mode):
    """Short 1 kHz episodes restart the rigs every few hundred steps, at different times: each
    restart lays the batch's delay history out again (delays of 0-8 periods, drawn anew), moves
    a restarted rig's noise stream to its new seed and starts its disturbance clock at 0."""
    randomize = {**EVERYTHING, "measurement_delay_steps": {"integers": [0, 8]}}
    native, sync = _pair(5, mode, control_hz=1000.0, duration_s=0.25, randomize=randomize)
    assert np.array_equal(native.reset(seed=11)[0], sync.reset(seed=11)[0])
    ended = _steps_equal(native, sync, 5, 1200, seed=5, info=("time_s",))
    assert ended >= 15, ended
    delays = {e.options.sensors.measurement_delay_steps for e in native.batch.envs}
    assert len(delays) > 1, delays

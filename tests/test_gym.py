"""``ftsmc/CartPole-v0``: Gymnasium's own checker, the documented reward, termination and
truncation, and that it is the same plant as ``ftsmc run swingup`` (a thin wrapper)."""

import math
import subprocess
import sys
import tempfile
import warnings
from pathlib import Path

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

import ftsmc.envs
import ftsmc.envs.gym_env as gym_env
from ftsmc.errors import ConfigError

ROOT = Path(__file__).resolve().parents[1]
#: check_env's only warnings: an observation Box with infinite bounds (theta is not wrapped, the
#: velocities have no bound), and, for actions in newtons, a Box that is not [-1, 1].
UNBOUNDED = ("observation space minimum value is -infinity",
             "observation space maximum value is infinity")
NOT_NORMALIZED = "we recommend using a symmetric and normalized space"


@pytest.mark.parametrize("options, expected", [
    ({}, (*UNBOUNDED, NOT_NORMALIZED)),
    ({"normalized_action": True}, UNBOUNDED),
    ({"imperfections": "sensors"}, (*UNBOUNDED, NOT_NORMALIZED)),
    ({"imperfections": "noise", "task": "balance"}, (*UNBOUNDED, NOT_NORMALIZED)),
])
def test_check_env_passes_with_only_the_documented_warnings(options, expected):
    env = gymnasium.make(gym_env.ENV_ID, **options)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)  # raises on any violation of the API
    messages = [str(w.message) for w in caught]
    assert len(messages) == len(expected)
    for text in expected:
        assert sum(text in m for m in messages) == 1, messages


def test_registered_id_and_gymnasiums_module_syntax_make_the_same_env():
    a = gymnasium.make("ftsmc.envs.gym_env:ftsmc/CartPole-v0")
    b = gymnasium.make(gym_env.ENV_ID)
    assert a.spec.id == b.spec.id == "ftsmc/CartPole-v0"
    assert isinstance(a.unwrapped, gym_env.CartPoleEnv)
    assert a.unwrapped.plant.guard.force_limit_n == 20.0
    assert a.action_space == gymnasium.spaces.Box(-20.0, 20.0, (1,), np.float64)


FRESH_MAKE = """
import sys, gymnasium
import gymnasium.error
assert "ftsmc.envs.gym_env" not in sys.modules
try:
    gymnasium.make("ftsmc/CartPole-v0")
except gymnasium.error.NamespaceNotFound as e:
    print("plain id:", type(e).__name__)
env = gymnasium.make("ftsmc.envs.gym_env:ftsmc/CartPole-v0")
obs, info = env.reset(seed=1)
print("module:id:", env.spec.id, type(env.unwrapped).__module__, obs.shape)
"""


def test_module_id_form_registers_and_makes_the_env_in_a_fresh_interpreter():
    """Gymnasium 1.x loads no entry-point plugins (1.0 removed ``load_plugin_envs``), so in a
    fresh interpreter the bare id is unknown until something imports ``ftsmc.envs.gym_env``;
    ``"ftsmc.envs.gym_env:ftsmc/CartPole-v0"`` makes Gymnasium import it first."""
    gym_src = Path(gymnasium.__file__).parent
    texts = [p.read_text() for p in gym_src.rglob("*.py")]
    assert not any("entry_points(" in t or "importlib.metadata" in t for t in texts)
    out = subprocess.run([sys.executable, "-c", FRESH_MAKE], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.splitlines() == [
        "plain id: NamespaceNotFound",
        "module:id: ftsmc/CartPole-v0 ftsmc.envs.gym_env (4,)",
    ]


def test_a_step_is_one_control_period_of_the_same_plant_and_guard():
    """Every Gymnasium step equals a step of the dm_env rig built with the same options, bit for
    bit, including the guard clamping a 50 N request to 20 N."""
    env = gym_env.CartPoleEnv(duration_s=1.0)
    plant = ftsmc.envs.make("mujoco", theta0=math.pi, duration_s=1.0)
    obs, info = env.reset(seed=0)
    ts = plant.reset()
    rng = np.random.default_rng(3)
    for k in range(300):
        u = np.array([50.0 if k == 10 else rng.uniform(-15.0, 15.0)])
        obs, r, terminated, truncated, info = env.step(u)
        ts = plant.step(u)
        ref = np.array([ts.observation[n] for n in ("theta", "theta_dot", "x", "x_dot")])
        assert np.array_equal(obs, ref) and info["time_s"] == plant.time
        assert info["force_n"] == plant.diagnostics()["force_n"]
    assert info["guard"]["clamped"] == plant.guard.counters["clamped"] == 1


def test_reward_is_the_documented_formula():
    env = gym_env.CartPoleEnv()
    env.reset()
    obs, r, *_, info = env.step(np.array([5.0]))
    theta, x = obs[0], obs[2]
    soft = env.unwrapped.plant.guard.soft_rail_limit_m
    expected = 0.5 * (1 + math.cos(theta)) - 0.1 * (x / soft) ** 2 - 0.01 * (5.0 / 20.0) ** 2
    assert r == pytest.approx(expected, abs=1e-15)
    # Hanging at rest is ~0, balanced upright at the centre with no force is exactly 1.
    assert gym_env.reward(math.pi, 0.0, 0.0, 0.45, 20.0) == pytest.approx(0.0, abs=1e-15)
    assert gym_env.reward(0.0, 0.0, 0.0, 0.45, 20.0) == 1.0


def test_the_duration_truncates_and_the_guard_terminates():
    env = gym_env.CartPoleEnv(duration_s=0.05)
    env.reset()
    flags = [env.step(np.zeros(1))[2:4] for _ in range(50)]
    assert flags[-1] == (False, True) and set(flags[:-1]) == {(False, False)}
    assert env.plant.stop_reason == "duration reached"
    with pytest.raises(RuntimeError, match="call reset"):
        env.step(np.zeros(1))

    env = gym_env.CartPoleEnv(duration_s=5.0)
    env.reset()
    for k in range(5000):  # noqa: B007  (k is read after the loop). Full force to +x: past the 0.45 m soft limit in well under 5 s
        obs, r, terminated, truncated, info = env.step(np.array([20.0]))
        if terminated or truncated:
            break
    assert terminated and not truncated and k < 1000
    assert info["stop_reason"].startswith("safe stop: cart at x =")
    assert obs[2] > 0.45 and info["guard"]["soft_limit_stops"] == 1


def test_imperfection_presets_reach_the_plant():
    env = gym_env.CartPoleEnv(imperfections="sensors", task="balance")
    obs, _ = env.reset()
    counts = 4096 / (2 * math.pi)
    for _ in range(20):
        obs, *_ = env.step(np.array([1.0]))
        # Quantised to whole pole-encoder counts (of the emulated rig's 4096 per revolution).
        assert abs(obs[0] * counts - round(obs[0] * counts)) < 1e-6
    noisy = gym_env.CartPoleEnv(imperfections="noise", task="balance")
    a = noisy.reset(seed=5)[0]
    b = noisy.reset(seed=5)[0]
    c = noisy.reset(seed=6)[0]
    assert np.array_equal(a, b) and not np.array_equal(a, c)


@pytest.mark.parametrize("options, name", [
    ({"backend": "sim"}, "backend"),
    ({"task": "spin"}, "task"),
    ({"imperfections": "bad"}, "imperfections"),
    ({"imperfections": {"mass": 2.0}}, "imperfections.mass"),
    ({"duration_s": -1.0}, "duration_s"),
    ({"render_mode": "ascii"}, "render_mode"),
    ({"backend": "hardware", "imperfections": "noise"}, "imperfections"),
])
def test_bad_options_name_the_option(options, name):
    with pytest.raises(ConfigError) as info:
        gym_env.CartPoleEnv(**options)
    assert info.value.parameter == name


@pytest.mark.serial  # the emulator runs in real time here
@pytest.mark.slow
def test_hardware_backend_on_the_emulator_truncates_at_the_duration():
    from ftsmc.envs.emulator import EmulatorOptions, EmulatorProcess

    with tempfile.TemporaryDirectory() as tmp, \
            EmulatorProcess(Path(tmp) / "rig", EmulatorOptions(theta0_rad=0.0)) as emu:
        env = gym_env.CartPoleEnv(backend="hardware", duration_s=0.05, plant_options=dict(
            port=emu.link, arm=True, calibration=emu.options.calibration_dict(),
            force_limit_n=10.0, initial="upright", control_timestep_s=0.005, rest_hold_s=0.02,
            watchdog_timeout_s=0.05))  # a loaded machine stalls a process for > 10 ms
        try:
            assert env.action_space.high[0] == 10.0
            obs, info = env.reset()
            assert info["time_s"] == 0.0 and abs(obs[0]) < 0.05
            steps = 0
            while True:
                obs, r, terminated, truncated, info = env.step(np.zeros(1))
                steps += 1
                if terminated or truncated:
                    break
            assert truncated and not terminated and info["stop_reason"] == "duration reached"
            assert info["time_s"] == pytest.approx(0.05, abs=1e-9) and steps <= 10
        finally:
            env.close()


def _joint_states(path: Path) -> np.ndarray:
    """``[x, theta, x_dot, theta_dot, force]`` of every /joint_states message of a log."""
    rows = []
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _, _, _, msg in reader.iter_decoded_messages(topics=["/joint_states"]):
            assert list(msg.name) == ["slider", "hinge"]
            rows.append((*msg.position, *msg.velocity, msg.effort[0]))
    return np.array(rows)


@pytest.mark.slow
def test_example_script_reproduces_ftsmc_run_swingup(tmp_path):
    """scripts/gym_swingup.py (the supervisor through the Gymnasium API) against the log that
    ``ftsmc run swingup`` writes, read back with the MCAP ROS 2 decoder: equal to 1e-12."""
    run = subprocess.run([sys.executable, "-m", "ftsmc.cli", "run", "swingup", "--no-progress",
                          "--out", str(tmp_path / "cli")], capture_output=True, text=True,
                         cwd=ROOT, timeout=300)
    assert run.returncode == 0, run.stderr
    script = subprocess.run([sys.executable, str(ROOT / "scripts" / "gym_swingup.py"), "--out",
                             str(tmp_path / "gym.npz")], capture_output=True, text=True,
                            cwd=ROOT, timeout=300)
    assert script.returncode == 0, script.stderr
    logged = _joint_states(tmp_path / "cli" / "run.mcap")
    gym = np.load(tmp_path / "gym.npz")
    ours = np.column_stack([gym["x"], gym["theta"], gym["x_dot"], gym["theta_dot"],
                            gym["force_n"]])
    assert logged.shape == ours.shape == (20000, 5)
    assert np.max(np.abs(logged - ours)) <= 1e-12
    # And it is the swing-up: upright at the end, as the run's summary says.
    wrapped = math.remainder(gym["theta"][-1], 2 * math.pi)  # caught at 2 pi: one turn over
    assert "upright from t =" in script.stdout and abs(wrapped) < 0.05

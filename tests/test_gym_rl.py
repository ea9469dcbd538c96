"""The learning ids ``ftsmc/CartPoleSwingup-v1`` and ``ftsmc/CartPoleBalance-v1``: their sizes,
the control rate, the observation layouts, rendering (a frame that is not blank, a video read
back), copies that go on bit for bit, and domain randomisation reproducible per seed."""

import copy
import math
import pickle
import warnings

import gymnasium
import numpy as np
import pytest
from gymnasium.utils import seeding
from gymnasium.utils.env_checker import check_env

import ftsmc.envs
import ftsmc.envs.gym_env as gym_env
from ftsmc.envs.gym_randomize import Randomization
from ftsmc.errors import ConfigError

ROBUSTNESS_BOX = "examples/sweeps/robustness.toml"
#: The pole's material in models/cart_pendulum.xml (rgba 0.85 0.45 0.1) in 8-bit RGB.
POLE_RGB = np.array([217, 115, 26])


def _run(env, actions, seed=None):
    obs, info = env.reset(seed=seed)
    rows = [obs]
    for a in actions:
        obs, r, terminated, truncated, info = env.step(np.array([a]))
        rows.append(np.append(obs, r))
        if terminated or truncated:
            break
    return rows, (terminated, truncated, info)


@pytest.mark.parametrize("env_id", [gym_env.SWINGUP_ID, gym_env.BALANCE_ID])
def test_check_env_passes_for_the_learning_ids(env_id):
    env = gymnasium.make(env_id)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    # Only the unbounded velocities and cart position (the angle is bounded as cos, sin).
    messages = sorted(str(w.message) for w in caught)
    assert len(messages) == 2 and all("infinity" in m for m in messages), messages
    assert env.spec.max_episode_steps == 500
    assert env.observation_space.shape == (5,) and env.action_space.high[0] == 1.0


def test_a_v1_step_is_20_ms_of_1_ms_physics_and_the_episode_is_500_steps():
    env = gymnasium.make(gym_env.SWINGUP_ID)
    plant = env.unwrapped.plant
    assert plant.control_timestep() == 0.02 and plant.physics_substeps == 20
    assert plant.physics_timestep_s == pytest.approx(1e-3, abs=1e-18)
    rows, (terminated, truncated, info) = _run(env, [0.0] * 600, seed=0)
    assert len(rows) == 501 and truncated and not terminated
    assert info["time_s"] == pytest.approx(10.0, abs=1e-9)
    # Hanging at rest, doing nothing: a return of about 0, far from the 500 of balancing.
    assert abs(sum(r[-1] for r in rows[1:])) < 1e-6


def test_control_hz_is_the_plant_with_that_period_bit_for_bit():
    env = gym_env.CartPoleEnv(control_hz=50, duration_s=2.0)
    plant = ftsmc.envs.make("mujoco", theta0=math.pi, duration_s=2.0,
                            control_timestep_s=0.02, physics_substeps=20)
    env.reset(seed=0)
    plant.reset()
    for k in range(100):
        u = 4.0 * math.sin(0.3 * k)
        obs, _, terminated, truncated, _ = env.step(np.array([u]))
        ts = plant.step(np.array([u]))
        assert np.array_equal(obs, [ts.observation[n] for n in ("theta", "theta_dot", "x",
                                                                 "x_dot")])
        assert (terminated or truncated) == ts.last()
        if ts.last():
            break
    assert k == 99


@pytest.mark.parametrize("options, name", [
    ({"control_hz": 0}, "control_hz"),
    ({"control_hz": 1001}, "control_hz"),
    ({"control_hz": 30}, "control_hz"),  # 33.3 ms is no whole number of 1 ms steps
    ({"control_hz": math.nan}, "control_hz"),
    ({"control_hz": 50, "plant_options": {"physics_substeps": 2}},
     "plant_options.physics_substeps"),
    ({"observation": "degrees"}, "observation"),
    ({"render_width": 8, "render_mode": "rgb_array"}, "render_width"),
    ({"randomize": {"mass": {"uniform": [1, 2]}}}, "randomize.mass"),
    ({"randomize": {}}, "randomize"),
    ({"frame_skip": 20}, "frame_skip"),
])
def test_bad_learning_options_name_the_option(options, name):
    with pytest.raises(ConfigError) as info:
        gym_env.CartPoleEnv(**options)
    assert info.value.parameter == name


def test_observation_layouts_are_the_same_state_and_info_keeps_the_raw_angle():
    actions = [0.0] * 200
    runs = {}
    for layout in gym_env.OBSERVATIONS:
        # Thrown upright at 15 rad/s: the pole turns over and over, theta runs past 2 pi.
        env = gym_env.CartPoleEnv(observation=layout, control_hz=100, duration_s=2.0,
                                  task="balance", plant_options={"theta_dot0": 15.0})
        env.reset(seed=1)
        obs, thetas = [], []
        for a in actions:
            o, r, terminated, truncated, info = env.step(np.array([a]))
            obs.append(o)
            thetas.append(info["theta_rad"])
            assert env.observation_space.contains(o)
            if terminated or truncated:
                break
        runs[layout] = np.array(obs), np.array(thetas)
    raw, theta = runs["raw"]
    assert np.array_equal(raw[:, 0], theta) and np.ptp(theta) > 2 * math.pi  # it spun over
    wrapped = runs["wrapped"][0]
    assert np.all((-math.pi <= wrapped[:, 0]) & (wrapped[:, 0] < math.pi))
    assert np.allclose(np.cos(wrapped[:, 0]), np.cos(theta), atol=1e-12)
    assert np.array_equal(wrapped[:, 1:], raw[:, 1:])
    sincos = runs["sincos"][0]
    assert np.array_equal(sincos[:, 0], np.cos(theta)) and np.array_equal(sincos[:, 1],
                                                                          np.sin(theta))
    assert np.array_equal(sincos[:, 2:], raw[:, 1:])


def _pole_pixels(frame: np.ndarray) -> np.ndarray:
    """The pixels within 40 (per channel) of the pole's colour; shaded sides stay within it."""
    return np.all(np.abs(frame.astype(int) - POLE_RGB) < 40, axis=-1)


def test_rgb_array_shows_the_pole_where_it_leans(monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    columns = {}
    for lean in (0.4, -0.4):
        env = gymnasium.make(gym_env.BALANCE_ID, render_mode="rgb_array",
                             plant_options={"theta0": lean})
        env.reset(seed=0)
        frame = env.render()
        assert frame.shape == (480, 480, 3) and frame.dtype == np.uint8
        assert frame.std() > 10.0  # not blank
        pole = _pole_pixels(frame)
        assert pole.sum() > 200, pole.sum()
        rows, cols = np.nonzero(pole)
        top = rows < np.percentile(rows, 20)  # the pole's upper end
        columns[lean] = cols[top].mean() - cols.mean()
        depth = gymnasium.make(gym_env.BALANCE_ID, render_mode="depth_array")
        depth.reset(seed=0)
        d = depth.render()
        assert d.shape == (480, 480) and np.isfinite(d).all() and d.std() > 0
        env.close()
        depth.close()
    # theta > 0 leans the tip toward -x, which the front camera shows on the left.
    assert columns[0.4] < -5 and columns[-0.4] > 5, columns


def test_human_mode_without_a_display_is_refused_at_construction(monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    with pytest.raises(ConfigError, match="DISPLAY is unset") as info:
        gym_env.CartPoleEnv(render_mode="human")
    assert info.value.parameter == "render_mode"
    assert "human" not in gym_env.CartPoleEnv().metadata["render_modes"]


@pytest.mark.slow
def test_record_video_writes_every_frame_of_an_episode(tmp_path):
    import imageio_ffmpeg
    from gymnasium.wrappers import RecordVideo

    env = RecordVideo(gymnasium.make(gym_env.BALANCE_ID, render_mode="rgb_array",
                                     duration_s=1.0, render_width=160, render_height=128),
                      str(tmp_path / "videos"), episode_trigger=lambda episode: True,
                      disable_logger=True)
    rows, (terminated, truncated, _) = _run(env, [0.0] * 100, seed=0)
    env.close()
    assert truncated and len(rows) == 51
    videos = sorted((tmp_path / "videos").glob("*.mp4"))
    assert [v.name for v in videos] == ["rl-video-episode-0.mp4"]
    reader = imageio_ffmpeg.read_frames(str(videos[0]))
    meta = next(reader)
    frames = [np.frombuffer(f, np.uint8).reshape(128, 160, 3) for f in reader]
    assert meta["size"] == (160, 128) and meta["fps"] == 50
    assert len(frames) == 51  # the reset's frame and one per step
    # Not blank, and it moves: the pole falls from its 0.1 rad lean within the second.
    assert min(f.std() for f in frames) > 10.0
    assert np.abs(frames[-1].astype(int) - frames[0]).mean() > 0.5


@pytest.mark.parametrize("imperfections", ["noise", "none"])
@pytest.mark.parametrize("copier", [copy.deepcopy, lambda e: pickle.loads(pickle.dumps(e))],
                         ids=["deepcopy", "pickle"])
def test_copies_of_a_fresh_and_a_running_env_go_on_bit_for_bit(copier, imperfections):
    env = gymnasium.make(gym_env.SWINGUP_ID, imperfections=imperfections).unwrapped
    fresh = copier(env)
    actions = [0.2 * math.sin(0.2 * k) for k in range(70)]
    ours, theirs = _run(env, actions, seed=4)[0], _run(fresh, actions, seed=4)[0]
    assert len(ours) == len(theirs) == 71
    assert all(np.array_equal(a, b) for a, b in zip(ours, theirs, strict=True))
    env.reset()  # an unseeded reset after a seeded episode: the noise stream goes on
    for a in actions[:37]:
        env.step(np.array([a]))
    running = copier(env)
    assert running.np_random.bit_generator.state == env.np_random.bit_generator.state
    for a in actions[37:]:
        ours, theirs = env.step(np.array([a])), running.step(np.array([a]))
        assert np.array_equal(ours[0], theirs[0]) and ours[1:4] == theirs[1:4]
        assert ours[4]["guard"] == theirs[4]["guard"] and ours[4]["time_s"] == theirs[4][
            "time_s"]
    # And the next episodes agree too (the noise generator was restored with the plant).
    assert np.array_equal(env.reset()[0], running.reset()[0])


@pytest.mark.parametrize("shared_memory", [False, True])
def test_async_vector_env_of_pickled_envs_equals_the_sync_one(shared_memory):
    """AsyncVectorEnv in spawned processes: each worker gets a running env by pickle."""
    def running_env():
        env = gymnasium.make(gym_env.SWINGUP_ID, imperfections="noise")
        env.reset(seed=9)
        env.step(np.array([0.5]))
        return env

    made = [running_env(), running_env()]
    fns = [lambda e=e: e for e in made]
    sync = gymnasium.vector.SyncVectorEnv([lambda e=e: copy.deepcopy(e) for e in made])
    spawned = gymnasium.vector.AsyncVectorEnv(fns, shared_memory=shared_memory,
                                              context="spawn")
    try:
        a_obs, _ = spawned.reset(seed=[3, 4])
        s_obs, _ = sync.reset(seed=[3, 4])
        assert np.array_equal(a_obs, s_obs) and not np.array_equal(a_obs[0], a_obs[1])
        for k in range(30):
            action = np.array([[math.sin(k)], [math.cos(k)]])
            a, s = spawned.step(action), sync.step(action)
            for x, y in zip(a[:4], s[:4], strict=True):
                assert np.array_equal(x, y)
    finally:
        spawned.close()
        sync.close()


def test_randomisation_draws_the_sweep_tables_reproducibly_per_seed():
    env = gym_env.CartPoleEnv(**gym_env.RL_DEFAULTS, randomize=ROBUSTNESS_BOX)
    o1, i1 = env.reset(seed=5)
    o2, i2 = env.reset(seed=5)
    o3, i3 = env.reset(seed=6)
    assert i1["randomized"] == i2["randomized"] != i3["randomized"]
    assert np.array_equal(o1, o2) and not np.array_equal(o1, o3)
    # The same draws as the sweep's own parser and generator give for Gymnasium's seed 5.
    expected, noise_seed = Randomization(ROBUSTNESS_BOX).draw(seeding.np_random(5)[0])
    # info reports a family without amplitude ("none") as {"kind": "none"}, the form of the
    # others, so that a vector env can stack the sub-envs' infos.
    family = expected["disturbance"]
    reported = {**expected, "disturbance": {"kind": family} if isinstance(family, str)
                else family}
    assert i1["randomized"] == reported and len(expected) == 11
    assert 0.8 <= expected["cart_mass_scale"] <= 1.2 and 16 <= expected["force_limit_n"] <= 24
    # They reach the plant: its true parameters and its guard.
    env.reset(seed=5)
    plant = env.plant
    nominal = plant.nominal_params
    assert plant.params.cart_mass_kg == pytest.approx(
        nominal.cart_mass_kg * expected["cart_mass_scale"], rel=1e-12)
    assert plant.guard.force_limit_n == expected["force_limit_n"]
    assert plant.options.sensors.seed == noise_seed
    # The action space keeps the undrawn limit: a unit action is 20 N, clamped by the guard.
    assert env.action_space.high[0] == 1.0
    _, _, _, _, info = env.step(np.array([1.0]))
    assert info["force_n"] == pytest.approx(min(20.0, expected["force_limit_n"]), abs=1e-12)
    # Unseeded resets draw afresh from the same stream.
    assert env.reset()[1]["randomized"] != expected


def test_randomize_takes_bare_and_sweep_style_keys_with_fixed_values():
    table = {"plant_options.pole_length_scale": {"uniform": [0.9, 1.1]},
             "measurement_delay_steps": {"integers": [0, 2]}, "cart_friction_n": 0.3}
    env = gym_env.CartPoleEnv(randomize=table, control_hz=50)
    _, info = env.reset(seed=0)
    drawn = info["randomized"]
    assert set(drawn) == {"pole_length_scale", "measurement_delay_steps", "cart_friction_n"}
    assert drawn["cart_friction_n"] == 0.3 and drawn["measurement_delay_steps"] in (0, 1, 2)
    assert env.plant.options.rig.cart_friction_n == 0.3
    assert env.plant.options.sensors.measurement_delay_steps == drawn[
        "measurement_delay_steps"]


@pytest.mark.slow
def test_a_learning_id_on_the_emulated_rig_goes_through_the_same_guard(tmp_path):
    """``ftsmc/CartPoleSwingup-v1`` with ``backend="hardware"`` on the lockstep emulator: 20 ms
    steps of two 10 ms device periods, unit actions times the rig's 10 N limit; a 3.0 action is
    clamped to 10 N by the guard in each period, a NaN or a bool is refused before anything is
    sent, and step() then waits for reset(), as on every other path (docs/guard.md)."""
    from ftsmc.envs.emulator import EmulatorOptions, EmulatorProcess
    from ftsmc.envs.safety import PlantStoppedError, UnsafeCommandError

    with EmulatorProcess(tmp_path / "rig", EmulatorOptions(lockstep=True)) as emu:
        env = gymnasium.make(gym_env.SWINGUP_ID, backend="hardware", plant_options={
            "port": emu.link, "arm": True, "calibration": emu.options.calibration_dict(),
            "force_limit_n": 10.0, "initial": "current", "rest_hold_s": 0.05,
            "link_timeout_s": 5.0})
        plant = env.unwrapped.plant
        try:
            # 50 Hz on a device whose tick is at most 10 ms: two device periods a step.
            assert plant.control_timestep() == 0.01 and env.action_space.high[0] == 1.0
            assert env.unwrapped.metadata["render_fps"] == 50
            env.reset(seed=0)
            _, _, _, _, info = env.step(np.array([3.0]))
            # Held over both device periods, clamped by the guard in each.
            assert info["guard"]["clamped"] == plant.guard.counters["clamped"] == 2
            assert info["time_s"] == pytest.approx(0.02, abs=1e-12)
            for bad, text in ((np.array([np.nan]), "action nan"),
                              (np.array([True]), "refused by the safety guard")):
                env.reset()
                env.step(np.zeros(1))
                sent = plant.run_statistics()["hw_commands_sent"]
                with pytest.raises(UnsafeCommandError, match=text):
                    env.step(bad)
                assert plant.run_statistics()["hw_commands_sent"] == sent
                assert plant.state.value == "configured"
                with pytest.raises(PlantStoppedError, match="call reset"):
                    env.step(np.zeros(1))
            with pytest.raises(TypeError, match="cannot be pickled"):
                pickle.dumps(env.unwrapped)
        finally:
            env.close()


def test_docs_option_table_is_option_defaults_and_rl_defaults():
    """docs/gym.md's options table lists every option of OPTION_DEFAULTS with its default, and
    the v1 column is RL_DEFAULTS."""
    from pathlib import Path

    text = (Path(__file__).resolve().parents[1] / "docs" / "gym.md").read_text()
    table = text[text.index("| option | default | v1 | meaning |"):].split("\n\n")[0]
    rows = [line.split("|")[1:4] for line in table.splitlines()[2:]]
    documented = {name.strip().strip("`"): (default.strip().strip("`"), v1.strip().strip("`"))
                  for name, default, v1 in rows}
    assert list(documented) == list(gym_env.OPTION_DEFAULTS)
    for name, default in gym_env.OPTION_DEFAULTS.items():
        assert documented[name][0] == repr(default).replace("'", '"'), name
        v1 = gym_env.RL_DEFAULTS.get(name)
        assert documented[name][1] == ("" if v1 is None else repr(v1).replace("'", '"')), name


HUMAN = """
import gymnasium, numpy as np
from OpenGL import GL
import ftsmc.envs.gym_env as g
env = gymnasium.make(g.BALANCE_ID, render_mode="human", render_width=320, render_height=240)
assert "human" in env.unwrapped.metadata["render_modes"]
env.reset(seed=0)
for _ in range(3):
    env.step(np.zeros(1))  # each step draws the window
GL.glReadBuffer(GL.GL_BACK)  # the frame just drawn (Mesa keeps it after the swap)
pixels = np.frombuffer(GL.glReadPixels(0, 0, 320, 240, GL.GL_RGB, GL.GL_UNSIGNED_BYTE),
                       np.uint8).reshape(240, 320, 3)
pole = np.all(np.abs(pixels.astype(int) - [217, 115, 26]) < 40, axis=-1).sum()
print(f"std {pixels.std():.1f} pole {pole}")
env.close()
"""


@pytest.mark.serial  # a real window on Xvfb
@pytest.mark.slow
def test_human_mode_draws_the_rig_in_a_window_on_xvfb():
    import shutil
    import subprocess
    import sys

    if shutil.which("xvfb-run") is None:
        pytest.skip("xvfb-run is not installed (scripts/install_system_deps.sh installs it)")
    out = subprocess.run(["xvfb-run", "-a", "-s", "-screen 0 1024x768x24", "env",
                          "MUJOCO_GL=glfw", sys.executable, "-c", HUMAN], capture_output=True,
                         text=True, timeout=180)
    assert out.returncode == 0, out.stderr[-2000:]
    std, pole = (float(v) for v in out.stdout.split()[1::2])
    assert std > 10.0 and pole > 0, out.stdout


FRAME = """
import sys, numpy as np, gymnasium, ftsmc.envs.gym_env as g
env = gymnasium.make(g.BALANCE_ID, render_mode="rgb_array", render_width=160, render_height=120)
env.reset(seed=0)
np.save(sys.argv[1], env.render())
env.close()
"""


def test_egl_and_osmesa_render_the_same_frame_headless(tmp_path):
    """Each backend in a fresh interpreter without a display (MUJOCO_GL is read at the first
    frame, PyOpenGL's platform when OpenGL is imported)."""
    import os
    import subprocess
    import sys

    frames = {}
    for backend in ("egl", "osmesa"):
        env = {k: v for k, v in os.environ.items()
               if k not in ("DISPLAY", "WAYLAND_DISPLAY", "PYOPENGL_PLATFORM")}
        env["MUJOCO_GL"] = backend
        path = tmp_path / f"{backend}.npy"
        out = subprocess.run([sys.executable, "-c", FRAME, str(path)], env=env,
                             capture_output=True, text=True, timeout=120)
        assert out.returncode == 0, out.stderr[-2000:]
        frames[backend] = np.load(path)
    assert frames["egl"].shape == (120, 160, 3) and frames["egl"].std() > 10.0
    # Here both are Mesa's software rasteriser (equal frames); a GPU's EGL may differ a little.
    assert np.abs(frames["egl"].astype(int) - frames["osmesa"]).mean() < 2.0

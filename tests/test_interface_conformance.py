"""One conformance suite for every cart-pendulum backend (see :mod:`ftsmc.envs.interface`).

Each backend is built by a factory below with a force limit of 10 N, the pole upright at rest and
the cart centred; the same assertions then run on all of them.
"""

import contextlib
import math
import tempfile
from pathlib import Path

import dm_env
import numpy as np
import pytest

import ftsmc.envs
from ftsmc.envs.interface import CART_POLE_OBSERVATIONS, OBSERVATION_UNITS
from ftsmc.envs.safety import PlantStoppedError, UnsafeCommandError
from ftsmc.errors import RunStoppedError

FORCE_LIMIT_N = 10.0


def _analytic(**options):
    return ftsmc.envs.make("pendulum", theta0=0.0, theta_dot0=0.0, disturbance="none",
                     force_limit_n=FORCE_LIMIT_N, **options)


def _mujoco(**options):
    pytest.importorskip("ftsmc.envs.mujoco_rig")
    return ftsmc.envs.make("mujoco", force_limit_n=FORCE_LIMIT_N, **options)


@contextlib.contextmanager
def _hardware(**options):
    """The hardware adapter on the device emulator (a child process on a real pty), pole upright
    at rest, cart centred. A 5 ms period: no tick is skipped even on a loaded 2-core machine, so
    ``env.time`` advances by exactly one period per step. The emulator runs in lockstep (its
    clock advances per host command), so a stalled host trips no watchdog: the watchdog is not
    the subject here (test_emulator.py tests it in real time)."""
    from ftsmc.envs.emulator import EmulatorOptions, EmulatorProcess

    with tempfile.TemporaryDirectory() as tmp, \
            EmulatorProcess(Path(tmp) / "rig", EmulatorOptions(theta0_rad=0.0,
                                                               lockstep=True)) as emu, \
            ftsmc.envs.make("hardware", port=emu.link, arm=True,
                      calibration=emu.options.calibration_dict(), force_limit_n=FORCE_LIMIT_N,
                      **{"initial": "upright", **options}, control_timestep_s=0.005,
                      rest_hold_s=0.02, link_timeout_s=5.0) as env:
        yield env


BACKENDS = {"analytic": _analytic, "mujoco": _mujoco, "hardware": _hardware}


@pytest.fixture(params=sorted(BACKENDS))
def env(request):
    # Every plant is a context manager (dm_env.Environment): closing the hardware adapter sends
    # zero force and DISARM, then its factory stops the emulator.
    with BACKENDS[request.param]() as env:
        yield env


def test_observation_spec_is_the_documented_one(env):
    spec = env.observation_spec()
    assert tuple(spec) == CART_POLE_OBSERVATIONS
    for name, s in spec.items():
        assert s.shape == () and s.dtype == np.float64 and s.name == name
        assert name in OBSERVATION_UNITS


def test_action_spec_is_force_in_newtons(env):
    a = env.action_spec()
    assert a.shape == (1,) and a.dtype == np.float64 and a.name == "force_n"
    assert float(a.minimum) == -FORCE_LIMIT_N and float(a.maximum) == FORCE_LIMIT_N


def test_reset_and_step_follow_dm_env(env):
    ts = env.reset()
    assert ts.step_type == dm_env.StepType.FIRST and env.time == 0.0
    for name, s in env.observation_spec().items():
        s.validate(np.asarray(ts.observation[name]))
    dt = env.control_timestep()
    assert dt > 0
    for k in range(1, 6):
        ts = env.step(np.zeros(1))
        assert ts.step_type == dm_env.StepType.MID
        assert ts.reward == 0.0 and ts.discount == 1.0
        assert env.time == pytest.approx(k * dt, abs=1e-12)


def test_first_observation_is_the_initial_state(env):
    ts = env.reset()
    obs = {k: float(v) for k, v in ts.observation.items()}
    assert obs == pytest.approx({"theta": 0.0, "theta_dot": 0.0, "x": 0.0, "x_dot": 0.0},
                                abs=1e-9)


def test_sign_convention_positive_force(env):
    env.reset()
    for _ in range(50):
        ts = env.step(np.array([5.0]))
    assert float(ts.observation["x"]) > 0 and float(ts.observation["x_dot"]) > 0
    assert float(ts.observation["theta"]) > 0  # the pole leans toward -x: CCW positive


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_nonfinite_force_is_rejected_and_counted(env, bad):
    env.reset()
    with pytest.raises(UnsafeCommandError):
        env.step(np.array([bad]))
    assert env.guard.counters["nonfinite"] == 1


def test_force_is_clamped_and_counted(env):
    env.reset()
    env.step(np.array([1e3]))
    assert env.diagnostics()["force_n"] == FORCE_LIMIT_N
    assert env.guard.counters["clamped"] == 1


def test_diagnostics_report_true_accelerations(env):
    env.reset()
    env.step(np.array([2.0]))
    d = env.diagnostics()
    if type(env).__module__.startswith("ftsmc.envs.hardware"):
        # A rig measures the force it applied (the device's echo), never accelerations.
        assert d["force_n"] == 2.0 and not {"theta_ddot", "x_ddot"} & set(d)
    else:
        assert {"theta_ddot", "x_ddot", "force_n"} <= set(d)
    assert all(math.isfinite(v) for v in d.values())


NOT_REAL_ACTIONS = [np.array([19j]), 15 + 15j, np.array([15 + 15j]), "1.5", np.array(["1.5"]),
                    True, np.array([True]), None, np.array([1.0, 2.0]), np.array([[1.0]]),
                    [1.0, 2.0], [], (19j,)]


@pytest.mark.parametrize("bad", NOT_REAL_ACTIONS, ids=repr)
def test_non_real_or_wrong_shape_actions_are_refused_before_the_actuator(env, bad):
    env.reset()
    env.step(np.array([1.0]))
    applied = env.diagnostics()["force_n"]
    with pytest.raises(UnsafeCommandError, match="never sent to the actuator"):
        env.step(bad)
    # Nothing was coerced and applied: the last applied force is the previous one (or zero, on
    # a rig that was stopped and disarmed).
    assert applied == 1.0 and env.diagnostics()["force_n"] in (applied, 0.0)


def test_every_backend_is_a_typed_plant(env):
    from ftsmc.envs.interface import CartPolePlant, GuardedPlant, Plant, RealTimePlant

    assert isinstance(env, Plant) and isinstance(env, GuardedPlant)
    assert isinstance(env, CartPolePlant) == (type(env).__name__ != "ReducedPendulumPlant")
    assert isinstance(env, RealTimePlant) == (type(env).__name__ == "HardwareCartPendulum")


# -- stopped until reset: one rule for every plant (docs/guard.md) ----------------------------


def _commands_sent(env) -> float:
    """Commands the plant sent to a device so far (a simulated plant has none: 0)."""
    stats = getattr(env, "run_statistics", None)
    return stats()["hw_commands_sent"] if stats is not None else 0.0


def _assert_stopped_until_reset(env, reason: str):
    """``step()`` is refused with the one-line message, sends nothing, leaves the plant as it
    is (time, stop reason, on hardware: disarmed), until ``reset()`` makes it run again."""
    time, sent = env.time, _commands_sent(env)
    for _ in range(3):
        with pytest.raises(PlantStoppedError) as raised:
            env.step(np.array([5.0]))
        assert str(raised.value) == f"stopped: call reset() before step() (the run ended: " \
                                    f"{reason})"
        assert isinstance(raised.value, RunStoppedError)
        assert env.time == time and env.stop_reason == reason and _commands_sent(env) == sent
        if hasattr(env, "state"):
            assert env.state.value == "configured"  # never re-armed, never homed by step()
    ts = env.reset()
    assert ts.first() and env.time == 0.0 and env.stop_reason is None
    ts = env.step(np.zeros(1))  # accepted again (a rig still past its soft limit may end at once)
    assert ts.mid() or env.stop_reason.startswith("safe stop: cart at x =")


def test_step_before_the_first_reset_is_refused(env):
    with pytest.raises(PlantStoppedError, match=r"^stopped: call reset\(\) before step\(\) "
                       r"\(never reset\)$"):
        env.step(np.zeros(1))
    assert _commands_sent(env) == 0.0
    if hasattr(env, "state"):
        assert env.state.value == "configured"  # a fresh step() did not arm
    assert env.reset().first()


@pytest.mark.parametrize("bad", [np.array([15 + 15j]), "5", True, math.nan], ids=repr)
def test_a_refusal_stops_the_plant_until_reset(env, bad):
    env.reset()
    env.step(np.array([1.0]))
    with pytest.raises(UnsafeCommandError) as raised:
        env.step(bad)
    _assert_stopped_until_reset(env, str(raised.value))


@contextlib.contextmanager
def _closing(env):
    with env:
        yield env


@pytest.mark.parametrize("backend", sorted(BACKENDS))
def test_a_guard_stop_stops_the_plant_until_reset(backend):
    """10 N (1.5 N on the rig) pushes the upright plant's cart past a 0.02 m soft rail limit:
    the guard stops the run (LAST, discount 0), and every later step() is refused until
    reset()."""
    # On the rig the motor is off after the stop and the emulator's clock runs in real time
    # until reset() arms again: a cart leaving at 0.62 m/s (10 N) reaches the end stop 0.75 s
    # later, and the pole falls, so a loaded machine failed the reset. 1.5 N leaves at 0.24 m/s
    # and the coasting cart (the pole falling) stays within 0.35 m (measured over 10 s); reset
    # takes the state as it is.
    extra = {"initial": "current"} if backend == "hardware" else {}
    push = 1.5 if backend == "hardware" else FORCE_LIMIT_N
    made = BACKENDS[backend](soft_rail_limit_m=0.02, **extra)
    with made if backend == "hardware" else _closing(made) as env:
        env.reset()
        for _ in range(400):
            ts = env.step(np.array([push]))
            if ts.last():
                break
        assert ts.last() and ts.discount == 0.0
        assert env.stop_reason.startswith("safe stop: cart at x =")
        _assert_stopped_until_reset(env, env.stop_reason)


@pytest.mark.parametrize("backend", sorted(BACKENDS))
def test_the_end_of_a_run_stops_the_plant_until_reset(backend):
    made = BACKENDS[backend](duration_s=0.05)
    with made if backend == "hardware" else _closing(made) as env:
        env.reset()
        ts = env.step(np.zeros(1))
        while not ts.last():
            ts = env.step(np.zeros(1))
        assert env.stop_reason == "duration reached" and ts.discount == 1.0
        _assert_stopped_until_reset(env, "duration reached")

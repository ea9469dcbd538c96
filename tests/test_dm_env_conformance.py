"""Every plant against dm_env's own conformance suite, ``dm_env.test_utils.EnvironmentTestMixin``.

The mixin builds a fresh plant per test and checks every time step against the specs (structure,
shape, dtype, bounds). Two of its checks encode dm_env's auto-reset convention (a fresh plant's
first ``step()`` is a reset, and so is a ``step()`` after ``LAST``), which these plants replace
on purpose with one rule for every plant (``envs/interface.py``, ``docs/guard.md``): such a
``step()`` raises :class:`ftsmc.envs.safety.PlantStoppedError` and sends nothing, because on
hardware an automatic reset re-arms the motor and drives the cart home. Those two mixin tests are
overridden below to pin the deviation; every other mixin check runs unchanged. The extra tests
pin what the mixin does not: unbounded actions get a plain ``specs.Array``, observations are the
spec's own type (an ``OrderedDict``), and the discount follows ``envs/interface.py`` (1 on a
truncation at the configured duration, 0 on a termination by the safety guard).
"""

import math
import tempfile
import unittest
from collections import OrderedDict
from pathlib import Path

import dm_env
import numpy as np
import pytest
from dm_env import specs
from plant_contract import StopUntilResetMixin

import ftsmc.envs
from ftsmc.envs.safety import PlantStoppedError

#: Steps of the longer action sequence; each plant below ends its run after fewer.
SEQUENCE_STEPS = 25


class _PlantTest(StopUntilResetMixin):
    """The mixin (with the stop-until-reset rule) plus a sequence that reaches the configured
    duration (LAST, then a refused step, then reset)."""

    plant = ""
    options: dict = {}

    def make_object_under_test(self):
        return ftsmc.envs.make(self.plant, **self.options)

    def make_action_sequence(self):
        # The spec's own test value (-force limit on bounded plants, 0 on unbounded ones) would
        # push the pendulum plants off their soft limits on long runs; a small constant force
        # keeps the run going until the configured duration.
        for _ in range(SEQUENCE_STEPS):
            yield np.full((1,), 0.1)

    def test_sequence_reaches_last_then_step_raises_until_reset(self):
        env = self.environment
        env.reset()
        types = []
        for a in self.make_action_sequence():
            types.append(env.step(a).step_type)
            if types[-1] is dm_env.StepType.LAST:
                break
        self.assertIs(types[-1], dm_env.StepType.LAST)
        reason = env.stop_reason
        for _ in range(3):  # every further step refused, the reason kept, nothing moved
            with self.assertRaisesRegex(PlantStoppedError,
                                        r"^stopped: call reset\(\) before step\(\) \(the run "
                                        r"ended: duration reached\)$"):
                env.step(np.full((1,), 0.1))
        self.assertEqual(env.stop_reason, reason)
        self.assertIs(env.reset().step_type, dm_env.StepType.FIRST)
        self.assertIsNone(env.stop_reason)
        self.assertIs(env.step(np.full((1,), 0.1)).step_type, dm_env.StepType.MID)

    def test_observation_is_the_spec_type(self):
        # Every plant, the hardware adapter included: reset, a mid-run step and the LAST step.
        env = self.environment
        spec = env.observation_spec()
        self.assertIsInstance(spec, OrderedDict)
        steps = [env.reset()]
        while not steps[-1].last():
            steps.append(env.step(np.full((1,), 0.1)))
        self.assertGreater(len(steps), 2)
        for ts in (steps[0], steps[1], steps[-1]):
            self.assertIs(type(ts.observation), type(spec))
            self.assertEqual(tuple(ts.observation), tuple(spec))


class VanDerPolTest(_PlantTest, unittest.TestCase):
    plant = "vdp"
    options = {"duration_s": 0.01}


class DuffingTest(_PlantTest, unittest.TestCase):
    plant = "duffing"
    options = {"duration_s": 0.01}


class PendulumTest(_PlantTest, unittest.TestCase):
    plant = "pendulum"
    options = {"duration_s": 0.01}


class BoundedPendulumTest(_PlantTest, unittest.TestCase):
    """With a force limit the spec's test value is the bound itself, -force_limit_n."""

    plant = "pendulum"
    options = {"duration_s": 0.01, "force_limit_n": 5.0}


class MujocoTest(_PlantTest, unittest.TestCase):
    plant = "mujoco"
    options = {"duration_s": 0.01}


class MujocoImperfectTest(_PlantTest, unittest.TestCase):
    """The measured (non-plain) observation path: encoders, noise, delay."""

    plant = "mujoco"
    options = {"duration_s": 0.01, "pole_counts_per_rev": 4096, "cart_counts_per_m": 20000.0,
               "velocity_from_counts": True, "theta_noise_std_rad": 1e-3, "seed": 1,
               "measurement_delay_steps": 2}


@pytest.mark.slow
class HardwareOnEmulatorTest(_PlantTest, unittest.TestCase):
    """The hardware adapter on the device emulator (a child process on a real pty). A 5 ms
    period so that no tick is skipped on a loaded machine, and a 50 ms device watchdog: a
    saturated 2-core machine stalls a process for more than the protocol's 10 ms now and then
    (as in tests/test_hardware_adapter.py)."""

    plant = "hardware"

    def make_object_under_test(self):
        from ftsmc.envs.emulator import EmulatorOptions, EmulatorProcess

        tmp = tempfile.TemporaryDirectory()
        self.addCleanup(tmp.cleanup)
        emu = EmulatorProcess(Path(tmp.name) / "rig", EmulatorOptions(theta0_rad=0.0,
                                                                      lockstep=True))
        emu.__enter__()
        # Cleanups run after the mixin's tearDown has closed the adapter (zero, DISARM).
        self.addCleanup(emu.__exit__, None, None, None)
        return ftsmc.envs.make("hardware", port=emu.link, arm=True,
                         calibration=emu.options.calibration_dict(), force_limit_n=10.0,
                         initial="upright", control_timestep_s=0.005, rest_hold_s=0.02,
                         link_timeout_s=5.0, duration_s=0.05)


# -- what the mixin does not check ------------------------------------------------------------


@pytest.mark.parametrize("name, options", [
    ("vdp", {}), ("duffing", {}), ("pendulum", {}), ("mujoco", {"force_limit_n": math.inf}),
])
def test_unbounded_actions_get_a_plain_array(name, options):
    spec = ftsmc.envs.make(name, **options).action_spec()
    assert type(spec) is specs.Array and spec.shape == (1,) and spec.dtype == np.float64
    # The spec's test value is therefore 0, a finite command the guard lets through.
    assert np.all(np.isfinite(spec.generate_value()))


@pytest.mark.parametrize("name, options", [
    ("vdp", {"u_limit": 3.0}), ("pendulum", {"force_limit_n": 3.0}), ("mujoco", {}),
])
def test_finite_limits_get_a_bounded_array(name, options):
    spec = ftsmc.envs.make(name, **options).action_spec()
    limit = options.get("u_limit", options.get("force_limit_n", 20.0))
    assert type(spec) is specs.BoundedArray
    assert float(spec.minimum) == -limit and float(spec.maximum) == limit


def _run_to_last(env, force_n):
    env.reset()
    discounts = []
    while True:
        ts = env.step(np.full((1,), force_n))
        discounts.append(ts.discount)
        if ts.last():
            return discounts, env.stop_reason


@pytest.mark.parametrize("name", ["pendulum", "mujoco"])
def test_discount_is_one_until_a_truncation_at_the_duration(name):
    env = ftsmc.envs.make(name, duration_s=0.05, **({"disturbance": "none"} if name == "pendulum"
                                              else {}))
    discounts, reason = _run_to_last(env, 0.0)
    assert reason == "duration reached"
    assert len(discounts) == 50 and set(discounts) == {1.0}


@pytest.mark.parametrize("name", ["pendulum", "mujoco"])
def test_discount_is_zero_on_a_termination_by_the_guard(name):
    # 20 N pushes the cart past a 0.05 m soft limit within ~0.1 s: the guard stops the run.
    options = {"force_limit_n": 20.0, "soft_rail_limit_m": 0.05, "duration_s": 5.0}
    if name == "pendulum":
        options["disturbance"] = "none"
    env = ftsmc.envs.make(name, **options)
    discounts, reason = _run_to_last(env, 20.0)
    assert reason.startswith("safe stop: cart at x =")
    assert discounts[-1] == 0.0 and set(discounts[:-1]) == {1.0}
    assert env.guard.counters["soft_limit_stops"] == 1

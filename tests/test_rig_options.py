"""The rig's option groups (ftsmc.envs.rig_options) and the shared physics
(ftsmc.envs.rig_physics)."""

from __future__ import annotations

import dataclasses
import math

import mujoco
import numpy as np
import pytest

import ftsmc.envs
from ftsmc.envs.emulator.options import EmulatorOptions
from ftsmc.envs.emulator.physics import EmulatorPhysics, rig_options
from ftsmc.envs.mujoco_rig import MujocoCartPendulum
from ftsmc.envs.rig_options import (
    LIMITS,
    DisturbanceOptions,
    EpisodeOptions,
    MujocoOptions,
    RigOptions,
    SensorOptions,
    option_defaults,
    option_names,
)
from ftsmc.envs.rig_physics import RigAddresses, RigPhysics, WarningWatch
from ftsmc.errors import ConfigError


def test_every_plant_option_belongs_to_exactly_one_group_and_make_lists_them():
    names = option_names()
    assert len(names) == len(set(names)) == 42
    assert ftsmc.envs.plant_options("mujoco") == names
    groups = (RigOptions, SensorOptions, DisturbanceOptions, EpisodeOptions)
    assert sum(len(dataclasses.fields(g)) for g in groups) == len(names)
    assert option_defaults()["model_xml"] is None


def test_options_are_frozen_and_normalised():
    rig = RigOptions(rail_half_travel_m=1, force_limit_n=15)
    assert isinstance(rig.rail_half_travel_m, float) and rig.force_limit_n == 15.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        rig.force_limit_n = 1e300
    assert rig.soft_limit_m == pytest.approx(0.95)
    assert RigOptions(rail="unlimited").soft_limit_m == math.inf
    assert RigOptions(physics_substeps=4).physics_timestep_s == 2.5e-4


def test_from_kwargs_routes_by_name_and_round_trips():
    kwargs = dict(rail="unlimited", theta0=0.2, seed=3, x_noise_std_m=1e-3,
                  disturbance="square", disturbance_pole_torque_nm=0.01, cart_mass_scale=1.2)
    options = MujocoOptions.from_kwargs(**kwargs)
    assert options.rig.rail == "unlimited" and options.rig.cart_mass_scale == 1.2
    assert options.sensors.seed == 3 and options.episode.theta0 == 0.2
    assert options.disturbances.disturbance == "square"
    again = options.as_kwargs()
    assert {k: again[k] for k in kwargs} == kwargs
    assert MujocoOptions.from_kwargs(**again) == options
    # The same rig through either door: the same observations, bit for bit.
    a, b = MujocoCartPendulum(**kwargs), MujocoCartPendulum.from_options(options)
    obs = []
    for env in (a, b):
        env.reset()
        obs.append([env.step(np.array([1.0])).observation["x"] for _ in range(50)])
    assert obs[0] == obs[1]


def test_unknown_options_are_refused_by_name():
    with pytest.raises(ConfigError, match="warp_drive must satisfy an option of the MuJoCo rig"):
        MujocoCartPendulum(warp_drive=1)


@pytest.mark.parametrize("name", ["force_limit_n", "cart_friction_n", "cart_mass_scale",
                                  "pole_length_scale", "x_noise_std_m", "theta_dot_noise_std_rad_s",
                                  "measurement_delay_steps", "pole_counts_per_rev",
                                  "actuator_time_constant_s", "duration_s"])
def test_each_bound_is_accepted_and_just_beyond_it_is_refused(name):
    bound = LIMITS[name]
    MujocoOptions.from_kwargs(**{name: bound})
    beyond = bound + 1 if isinstance(bound, int) else bound * (1 + 1e-9)
    with pytest.raises(ConfigError) as info:
        MujocoOptions.from_kwargs(**{name: beyond})
    shown = str(bound) if isinstance(bound, int) else f"{bound:g}"
    assert info.value.parameter == name and shown in str(info.value)


def test_rig_physics_addresses_geometry_and_warning_watch(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # MuJoCo logs the warning to ./MUJOCO_LOG.TXT
    physics = RigPhysics(RigOptions(rail="unlimited"))
    m, a = physics.model, physics.addresses
    assert a == RigAddresses.of(m)
    assert m.jnt_qposadr[m.joint("hinge").id] == a.q_theta
    assert m.jnt_dofadr[m.joint("slider").id] == a.v_x
    physics.set_state(0.1, -0.2, 0.3, 0.4)
    assert physics.state() == (0.1, -0.2, 0.3, 0.4)
    mxx, jp, ml = physics.theta_channel_inertia()
    assert (mxx, jp, ml) == (pytest.approx(1.1), pytest.approx(0.1 * 0.25 / 3), 0.1 * 0.25)
    watch = physics.warnings
    assert isinstance(watch, WarningWatch) and not watch.rose()
    physics.data.qvel[a.v_theta] = 1e12  # beyond MuJoCo's divergence threshold
    mujoco.mj_step(m, physics.data)
    assert watch.rose()
    message = physics.warning_message()
    assert "mjWARN_BADQVEL (count 1" in message and not watch.rose()  # rebased


def test_the_emulator_simulates_the_shared_rig_physics():
    options = EmulatorOptions(rail_half_travel_m=0.6, end_stop_m=0.55, newtons_per_full_scale=30.0)
    emulated = EmulatorPhysics(options)
    assert isinstance(emulated.rig, RigPhysics)
    assert emulated.rig.options == rig_options(options)
    m = emulated.model
    assert m.opt.timestep == options.physics_dt_s
    assert m.jnt_range[m.joint("slider").id, 1] == 0.6
    assert m.actuator_forcerange[0, 1] == 30.0
    assert emulated.theta == options.theta0_rad and emulated.x == options.x0_m

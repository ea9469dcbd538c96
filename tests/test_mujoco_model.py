"""The MJCF model (models/*.xml) and its programmatic variants (ftsmc.envs.mujoco_rig.rig_spec).

Like dm_control's ``lqr_test``, the analytic answer is checked against the simulator: with
friction, damping, armature and limits off, MuJoCo's accelerations must equal Eq. (42) and the
full cart-pole cart equation.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET

import mujoco
import numpy as np
import pytest

from ftsmc import mjcf_models as models
from ftsmc.envs.mujoco_rig import MujocoCartPendulum, rig_model, rig_spec, xml_defaults
from ftsmc.models import CartPoleParameters, ReducedPendulumModel

FRICTIONLESS = dict(cart_friction_n=0.0, cart_damping_ns_m=0.0, pivot_damping_nms_rad=0.0,
                    cart_armature_kg=0.0, pivot_armature_kgm2=0.0, rail="unlimited")


def test_model_path_helpers():
    assert models.available_models() == ["cart_pendulum.xml", "scene.xml"]
    assert models.model_path().name == "cart_pendulum.xml"
    assert models.model_path("scene.xml").is_file()
    with pytest.raises(FileNotFoundError, match="available: cart_pendulum.xml, scene.xml"):
        models.model_path("cartpole.xml")


def test_xml_follows_menagerie_conventions():
    rig = ET.parse(models.model_path()).getroot()
    compiler = rig.find("compiler")
    assert compiler.attrib == {"angle": "radian", "autolimits": "true"}
    order = [child.tag for child in rig]
    assert order == ["compiler", "option", "default", "asset", "worldbody", "actuator", "sensor",
                     "keyframe"]
    # The rig file has no floor, light or camera; the scene adds them and includes the rig.
    assert not rig.findall(".//light") and not rig.findall(".//camera")
    scene = ET.parse(models.model_path("scene.xml")).getroot()
    assert scene.find("include").attrib["file"] == "cart_pendulum.xml"
    m = mujoco.MjModel.from_xml_path(str(models.model_path("scene.xml")))
    assert m.ncam == 2 and m.nlight == 1 and m.geom("floor").type == mujoco.mjtGeom.mjGEOM_PLANE


def test_xml_encodes_the_paper_parameters_exactly():
    m = mujoco.MjModel.from_xml_path(str(models.model_path()))
    p = CartPoleParameters()
    assert m.opt.gravity[2] == -p.gravity_m_s2
    assert m.body("cart").mass[0] == p.cart_mass_kg
    assert m.body("pole").mass[0] == p.pole_mass_kg
    np.testing.assert_allclose(m.body("pole").ipos, [0, 0, p.half_length_m], rtol=0, atol=0)
    rod = p.pole_mass_kg * p.pole_length_m**2 / 12.0
    np.testing.assert_allclose(m.body("pole").inertia[:2], rod, rtol=1e-14)
    # The visual rod spans exactly the pole length from the pivot.
    assert m.geom("pole").size[1] * 2 == pytest.approx(p.pole_length_m, rel=1e-15)
    assert m.geom("pole").pos[2] == pytest.approx(p.half_length_m, rel=1e-15)


def test_xml_joints_actuator_and_sensors():
    m = mujoco.MjModel.from_xml_path(str(models.model_path()))
    slider, hinge = m.joint("slider"), m.joint("hinge")
    assert slider.type == mujoco.mjtJoint.mjJNT_SLIDE and hinge.type == mujoco.mjtJoint.mjJNT_HINGE
    np.testing.assert_array_equal(slider.axis, [1, 0, 0])
    np.testing.assert_array_equal(hinge.axis, [0, -1, 0])
    assert slider.limited[0] and not hinge.limited[0]
    np.testing.assert_array_equal(slider.range, [-0.5, 0.5])
    act = m.actuator("force")
    assert act.trntype == mujoco.mjtTrn.mjTRN_JOINT and act.trnid[0] == slider.id
    assert act.gear[0] == 1.0
    np.testing.assert_array_equal(act.ctrlrange, [-20, 20])
    np.testing.assert_array_equal(act.forcerange, [-20, 20])
    sensors = {m.sensor(i).name: (m.sensor(i).type, m.sensor(i).objid[0])
               for i in range(m.nsensor)}
    assert sensors["theta"] == (mujoco.mjtSensor.mjSENS_JOINTPOS, hinge.id)
    assert sensors["x"] == (mujoco.mjtSensor.mjSENS_JOINTPOS, slider.id)
    assert sensors["theta_dot"] == (mujoco.mjtSensor.mjSENS_JOINTVEL, hinge.id)
    assert sensors["x_dot"] == (mujoco.mjtSensor.mjSENS_JOINTVEL, slider.id)
    # The environment's defaults are the XML's numbers.
    defaults = xml_defaults()
    env = MujocoCartPendulum()
    assert defaults == {"cart_friction_n": 0.1, "cart_damping_ns_m": 0.1,
                        "pivot_damping_nms_rad": 1e-4, "force_limit_n": 20.0,
                        "rail_half_travel_m": 0.5}
    em = env.mj_model
    assert em.dof_frictionloss[em.joint("slider").dofadr[0]] == defaults["cart_friction_n"]
    assert em.dof_damping[em.joint("hinge").dofadr[0]] == defaults["pivot_damping_nms_rad"]


def _models_under_test():
    return {
        "rig.xml": mujoco.MjModel.from_xml_path(str(models.model_path())),
        "scene.xml": mujoco.MjModel.from_xml_path(str(models.model_path("scene.xml"))),
        "rig unlimited": rig_model(rail="unlimited"),
        "scene unlimited": rig_model(scene=True, rail="unlimited"),
        "rig lag, long rail": rig_model(rail_half_travel_m=1.0, actuator_time_constant_s=0.01),
    }


@pytest.mark.parametrize("name", list(_models_under_test()))
def test_one_second_of_random_in_range_forces_raises_no_warning(name):
    """Menagerie's generic model test: noise inside ctrlrange, no MuJoCo warning."""
    m = _models_under_test()[name]
    d = mujoco.MjData(m)
    rng = np.random.default_rng(1)
    lo, hi = m.actuator_ctrlrange[0]
    for start in ("upright", "hanging"):
        mujoco.mj_resetDataKeyframe(m, d, m.key(start).id)
        for _ in range(int(round(1.0 / m.opt.timestep))):
            d.ctrl[:] = rng.uniform(lo, hi)
            mujoco.mj_step(m, d)
        assert not d.warning.number.any(), dict(zip(
            [mujoco.mjtWarning(i).name for i in range(len(d.warning.number))],
            d.warning.number, strict=True))
        assert np.all(np.isfinite(d.qpos)) and np.all(np.isfinite(d.qvel))
        assert d.time == pytest.approx(1.0)


def _random_states(n, seed):
    rng = np.random.default_rng(seed)
    return (rng.uniform(-math.pi, math.pi, n), rng.uniform(-15, 15, n), rng.uniform(-2, 2, n),
            rng.uniform(-3, 3, n), rng.uniform(-20, 20, n))


@pytest.mark.parametrize(
    "scales",
    [{}, {"cart_mass_kg": 2.5, "pole_mass_kg": 0.37, "pole_length_m": 0.8}],
    ids=["paper", "perturbed"],
)
def test_mujoco_accelerations_equal_eq42_and_the_cart_equation(scales):
    params = CartPoleParameters(**scales)
    model = ReducedPendulumModel(params)
    m = rig_model(params=params, **FRICTIONLESS)
    d = mujoco.MjData(m)
    qx, qth = m.joint("slider").qposadr[0], m.joint("hinge").qposadr[0]
    vx, vth = m.joint("slider").dofadr[0], m.joint("hinge").dofadr[0]
    theta, theta_dot, x, x_dot, force = _random_states(64, seed=3)
    mj_th_dd, mj_x_dd = [], []
    for i in range(64):
        d.qpos[qth], d.qpos[qx] = theta[i], x[i]
        d.qvel[vth], d.qvel[vx] = theta_dot[i], x_dot[i]
        d.ctrl[0] = force[i]
        mujoco.mj_forward(m, d)
        assert d.nefc == 0  # no constraint acts: pure rigid-body dynamics
        mj_th_dd.append(d.qacc[vth])
        mj_x_dd.append(d.qacc[vx])
    eq42 = model.f(theta, theta_dot, 0.0) + model.b(theta, theta_dot, 0.0) * force
    np.testing.assert_allclose(mj_th_dd, eq42, rtol=1e-8, atol=1e-12)
    cart = params.cart_acceleration(theta, theta_dot, np.asarray(mj_th_dd), force)
    np.testing.assert_allclose(mj_x_dd, cart, rtol=1e-8, atol=1e-12)
    # The scalar fast path used by the controller agrees as well.
    f0, b0 = model.f_b(theta[0], theta_dot[0], 0.0)
    assert mj_th_dd[0] == pytest.approx(f0 + b0 * force[0], rel=1e-8)


def test_sign_convention_of_theta_and_force():
    m = rig_model(**FRICTIONLESS)
    d = mujoco.MjData(m)
    vx, vth = m.joint("slider").dofadr[0], m.joint("hinge").dofadr[0]
    # Upright at rest, positive force: the cart accelerates toward +x and the pole falls toward
    # positive theta (the tip lags behind, toward -x), as Eq. (42) with b > 0 says.
    d.ctrl[0] = 5.0
    mujoco.mj_forward(m, d)
    assert d.qacc[vx] > 0 and d.qacc[vth] > 0
    # theta > 0: the tip is at x < cart x (counter-clockwise in the front view, x right, z up).
    mujoco.mj_resetData(m, d)
    d.qpos[m.joint("hinge").qposadr[0]] = 0.3
    mujoco.mj_forward(m, d)
    pole = d.body("pole")
    tip = pole.xpos + pole.xmat.reshape(3, 3) @ np.array([0.0, 0.0, 0.5])
    assert tip[0] < d.body("cart").xpos[0]
    assert tip[0] == pytest.approx(-0.5 * math.sin(0.3), rel=1e-12)
    assert tip[2] - pole.xpos[2] == pytest.approx(0.5 * math.cos(0.3), rel=1e-12)
    # Hanging down is theta = pi (keyframe "hanging").
    mujoco.mj_resetDataKeyframe(m, d, m.key("hanging").id)
    mujoco.mj_forward(m, d)
    assert d.geom("pole").xpos[2] < d.body("pole").xpos[2]


def test_unlimited_variant_is_built_from_the_same_xml():
    m = rig_model(rail="unlimited")
    base = mujoco.MjModel.from_xml_path(str(models.model_path()))
    assert not m.jnt_limited[m.joint("slider").id]
    names = {m.geom(i).name for i in range(m.ngeom)}
    assert names == {"rail", "cart", "pole"}
    assert m.geom("rail").size[1] == pytest.approx(50.0)
    assert m.body("pole").mass[0] == base.body("pole").mass[0]
    d = mujoco.MjData(m)
    d.ctrl[0] = 20.0
    for _ in range(3000):
        mujoco.mj_step(m, d)
    assert d.qpos[m.joint("slider").qposadr[0]] > 20.0
    assert not d.warning.number.any()


def test_finite_rail_moves_the_end_stops_with_the_travel():
    m = rig_model(rail_half_travel_m=0.8)
    np.testing.assert_array_equal(m.joint("slider").range, [-0.8, 0.8])
    assert m.geom("end_stop_right").pos[0] == pytest.approx(0.91)
    assert m.geom("end_stop_left").pos[0] == pytest.approx(-0.91)
    # The cart pushed into the stop is held there (joint limit) without a warning.
    d = mujoco.MjData(m)
    d.ctrl[0] = 20.0
    for _ in range(3000):
        mujoco.mj_step(m, d)
    assert d.qpos[m.joint("slider").qposadr[0]] == pytest.approx(0.8, abs=0.02)
    assert not d.warning.number.any()


def test_builder_options_reach_the_compiled_model():
    m = rig_model(cart_friction_n=0.3, cart_damping_ns_m=2.0, pivot_damping_nms_rad=1e-3,
                  cart_armature_kg=0.05, pivot_armature_kgm2=1e-4, force_limit_n=12.0,
                  actuator_time_constant_s=0.02, timestep_s=2.5e-4, integrator="RK4")
    vx, vth = m.joint("slider").dofadr[0], m.joint("hinge").dofadr[0]
    assert m.dof_frictionloss[vx] == 0.3 and m.dof_damping[vx] == 2.0
    assert m.dof_damping[vth] == 1e-3
    assert m.dof_armature[vx] == 0.05 and m.dof_armature[vth] == 1e-4
    np.testing.assert_array_equal(m.actuator_ctrlrange[0], [-12, 12])
    np.testing.assert_array_equal(m.actuator_forcerange[0], [-12, 12])
    assert m.actuator_dyntype[0] == mujoco.mjtDyn.mjDYN_FILTEREXACT
    assert m.actuator_dynprm[0, 0] == 0.02 and m.na == 1
    assert m.opt.timestep == 2.5e-4 and m.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4
    unlimited_force = rig_model(force_limit_n=math.inf)
    assert not unlimited_force.actuator_ctrllimited[0]
    assert not unlimited_force.actuator_forcelimited[0]


def test_builder_keeps_the_pole_a_uniform_rod():
    spec = rig_spec(params=CartPoleParameters(pole_mass_kg=0.2, pole_length_m=0.9))
    m = spec.compile()
    pole = m.body("pole")
    assert pole.mass[0] == 0.2
    np.testing.assert_allclose(pole.ipos, [0, 0, 0.45], rtol=1e-15)
    np.testing.assert_allclose(pole.inertia[:2], 0.2 * 0.81 / 12, rtol=1e-14)
    assert m.geom("pole").size[1] == pytest.approx(0.45)


def test_with_the_other_hinge_sign_the_force_enters_eq42_negated():
    """paper note 13: with theta positive toward +x (hinge axis +y), Eq. (42) needs u = -F_x."""
    spec = rig_spec(**FRICTIONLESS)
    spec.joint("hinge").axis = [0.0, 1.0, 0.0]
    m = spec.compile()
    d = mujoco.MjData(m)
    model = ReducedPendulumModel()
    theta, theta_dot, _, _, force = _random_states(16, seed=9)
    for th, w, f in zip(theta, theta_dot, force, strict=True):
        d.qpos[:] = [0.0, th]
        d.qvel[:] = [0.0, w]
        d.ctrl[0] = f
        mujoco.mj_forward(m, d)
        f0, b0 = model.f_b(th, w, 0.0)
        assert d.qacc[1] == pytest.approx(f0 - b0 * f, rel=1e-8, abs=1e-12)
        if abs(b0 * f) > 1e-3:
            assert d.qacc[1] != pytest.approx(f0 + b0 * f, rel=1e-6)


def test_option_defaults_are_the_xml_numbers():
    from ftsmc.envs.rig_options import RigOptions

    rig = RigOptions()
    for name, value in xml_defaults().items():
        assert getattr(rig, name) == value, name


def test_geometry_is_read_from_the_compiled_model_and_agrees_with_the_drawing_defaults():
    from ftsmc.envs.rig_physics import RigGeometry
    from ftsmc.io import CartPoleGeometry

    env = MujocoCartPendulum()
    g = env.geometry
    assert g == RigGeometry.of(mujoco.MjModel.from_xml_path(str(models.model_path())))
    drawing = CartPoleGeometry()
    for name in ("pole_length_m", "rail_half_travel_m", "cart_size_m", "pole_radius_m",
                 "pivot_offset_m", "cart_mass_kg", "pole_mass_kg"):
        assert getattr(g, name) == pytest.approx(getattr(drawing, name), abs=1e-12), name
    assert env.rail_half_travel_m == 0.5 and g.rail_limited
    assert g.parameters() == CartPoleParameters() == env.nominal_params
    # Variants: the numbers follow the model, not a copy.
    varied = MujocoCartPendulum(rail_half_travel_m=0.8, pole_length_scale=1.5,
                                pole_mass_scale=2.0, cart_mass_scale=0.5).geometry
    assert varied.rail_half_travel_m == 0.8
    assert varied.pole_length_m == pytest.approx(0.75, rel=1e-15)
    assert (varied.pole_mass_kg, varied.cart_mass_kg) == (pytest.approx(0.2), pytest.approx(0.5))
    unlimited = MujocoCartPendulum(rail="unlimited")
    assert unlimited.rail_half_travel_m == 50.0 and not unlimited.geometry.rail_limited
    with pytest.raises(AttributeError):
        env.rail_half_travel_m = 1.0  # read-only


def test_model_xml_replaces_the_rig_and_the_scales_refer_to_its_numbers(tmp_path):
    text = models.model_path().read_text()
    heavier = text.replace('<inertial pos="0 0 0.25" mass="0.1"', '<inertial pos="0 0 0.25" '
                           'mass="0.2"')
    assert heavier != text
    path = tmp_path / "heavy_pole.xml"
    path.write_text(heavier)
    env = MujocoCartPendulum(model_xml=str(path), pole_mass_scale=1.5)
    assert env.nominal_params.pole_mass_kg == 0.2
    assert env.params.pole_mass_kg == pytest.approx(0.3, rel=1e-15)
    assert env.mj_model.body("pole").mass[0] == pytest.approx(0.3, rel=1e-15)
    assert env.options.rig.model_xml == str(path)


def test_a_model_files_nominal_parameters_are_compiled_once_per_version_of_the_file(tmp_path):
    """``nominal_parameters`` (what every rig built from a file reads) equals the compiled
    file's, is compiled once for a file as it is, and anew once the file changes."""
    import os

    from ftsmc.envs.rig_physics import RigGeometry, _nominal_parameters, nominal_parameters

    path = tmp_path / "rig.xml"
    text = models.model_path().read_text()
    path.write_text(text)
    first = nominal_parameters(str(path))
    assert first == RigGeometry.of(mujoco.MjModel.from_xml_path(str(path))).parameters()
    assert first == nominal_parameters() == CartPoleParameters()
    hits = _nominal_parameters.cache_info().hits
    assert nominal_parameters(str(path)) is first
    assert _nominal_parameters.cache_info().hits == hits + 1
    heavier = text.replace('<inertial pos="0 0 0" mass="1"', '<inertial pos="0 0 0" mass="2.5"',
                           1)  # the cart's
    assert heavier != text
    path.write_text(heavier)
    stat = os.stat(path)
    os.utime(path, ns=(stat.st_atime_ns, stat.st_mtime_ns + 1_000_000))  # a later version
    assert nominal_parameters(str(path)).cart_mass_kg == 2.5
    assert MujocoCartPendulum(model_xml=str(path)).nominal_params.cart_mass_kg == 2.5

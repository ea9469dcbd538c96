"""The batch engine: vectorised FTSMC (ftsmc.batch), N MuJoCo rigs (ftsmc.envs.batch_mujoco) and the
batched closed loop (ftsmc.experiment.batch_runner) against the scalar laws, env and runner."""

import math

import numpy as np
import pytest
from law_cases import varied_laws

import ftsmc.envs
from ftsmc.batch import BatchFTSMC
from ftsmc.batch_swingup import BatchSwingUp
from ftsmc.errors import ConfigError
from ftsmc.experiment import runner, scenarios
from ftsmc.experiment.batch_runner import batch_key, run_batch, run_many, run_single
from ftsmc.gains import paper_gains
from ftsmc.laws import LAWS
from ftsmc.models import CartPoleParameters, ReducedPendulumModel
from ftsmc.swingup import SupervisorGains, SwingUpSupervisor

N = 6
DT = 1e-3


def _random_walks(seed, steps, n):
    rng = np.random.default_rng(seed)
    x1 = 0.4 + np.cumsum(rng.normal(0.0, 0.01, (steps, n)), axis=0)
    x2 = np.cumsum(rng.normal(0.0, 0.2, (steps, n)), axis=0)
    return x1, x2


def _laws(name, sdot_source):
    """N scalar laws with different nominal models, gains and limits (two of them clamp)."""
    return varied_laws(name, sdot_source, N, DT)


#: The batch's two engines: its law compiled (ftsmc/compiled, where a C compiler is present:
#: `make test` installs one) and numpy's step.
ENGINES = {"compiled": "1", "numpy": "0"}


def _assert_engine(engine, batch):
    """``batch`` (a BatchFTSMC or BatchSwingUp built under ``engine``) runs on that engine."""
    if engine == "compiled":
        assert batch.kernel is not None, batch.kernel_status
    else:
        assert batch.kernel is None


@pytest.mark.parametrize("engine", list(ENGINES))
@pytest.mark.parametrize("sdot_source", ["model", "difference", "observer"])
@pytest.mark.parametrize("name", list(LAWS))
def test_batch_law_equals_the_scalar_law_bit_for_bit_on_the_same_inputs(name, sdot_source,
                                                                         engine, monkeypatch):
    monkeypatch.setenv("FTSMC_KERNEL", ENGINES[engine])
    scalar = _laws(name, sdot_source)
    batch = BatchFTSMC.from_laws(_laws(name, sdot_source))
    _assert_engine(engine, batch)
    x1, x2 = _random_walks(1, 1500, N)
    saturated = 0
    for k in range(len(x1)):
        t = k * DT
        r, rd, rdd = 0.5 * math.sin(t), 0.5 * math.cos(t), -0.5 * math.sin(t)
        u = batch.compute(t, x1[k], x2[k], r, rd, rdd)
        expected = [law.compute(t, x1[k, i], x2[k, i], r, rd, rdd)
                    for i, law in enumerate(scalar)]
        np.testing.assert_array_equal(u, expected)
        np.testing.assert_array_equal(batch.internals(),
                                      np.array([law.internals() for law in scalar]).T)
        np.testing.assert_array_equal(batch.saturated, [law.saturated for law in scalar])
        saturated += int(batch.saturated.sum())
    # The projection and the frozen integration were exercised, and ended where the scalars did.
    assert saturated > 0
    np.testing.assert_array_equal(batch.z, [law.surface.z for law in scalar])
    np.testing.assert_array_equal(batch.b_guard_count, [law.b_guard_count for law in scalar])


def test_batch_law_is_bit_for_bit_with_pythons_elementary_functions_element_by_element(
        monkeypatch):
    """Where numpy's cosh and power are SIMD loops and neither its float_power nor its expm1
    (real or complex) can stand in for the C library's pow and tanh, the exact batch calls
    Python's own, element by element: that path equals the scalar law too."""
    import ftsmc.elementary

    monkeypatch.setattr(ftsmc.elementary, "LIBM_COSH", False)
    monkeypatch.setattr(ftsmc.elementary, "LIBM_POWER", False)
    monkeypatch.setattr(ftsmc.elementary, "LIBM_TANH_BY_EXPM1", False)
    monkeypatch.setattr(ftsmc.elementary, "LIBM_FLOAT_POWER", False)
    monkeypatch.setattr(ftsmc.elementary, "LIBM_TANH_BY_COMPLEX_EXPM1", False)
    monkeypatch.setenv("FTSMC_KERNEL", "0")  # the numpy step's functions are the subject
    scalar = _laws("remark3", "observer")
    batch = BatchFTSMC.from_laws(_laws("remark3", "observer"))
    x1, x2 = _random_walks(3, 400, N)
    for k in range(len(x1)):
        t = k * DT
        u = batch.compute(t, x1[k], x2[k], 0.1, 0.0, 0.0)
        np.testing.assert_array_equal(u, [law.compute(t, x1[k, i], x2[k, i], 0.1, 0.0, 0.0)
                                          for i, law in enumerate(scalar)])
        np.testing.assert_array_equal(batch.internals(),
                                      np.array([law.internals() for law in scalar]).T)


def test_the_constants_the_batch_reads_are_public_and_read_only():
    model = ReducedPendulumModel(CartPoleParameters(cart_mass_kg=1.3, pole_length_m=0.4))
    c = model.f_b_constants
    x1, x2 = 0.3, -1.2
    s, co = math.sin(x1), math.cos(x1)
    den = c.l * (c.four_thirds_M - c.m * co * co)
    assert model.f_b(x1, x2, 0.0) == ((c.two_g_M * s - c.m_l * x2 * x2 * s * co) / den,
                                      2.0 * co / den)
    law = LAWS["remark3"](model, dt=DT, sdot_filter_s=0.02)
    assert law.sdot_blend == DT / (0.02 + DT)
    with pytest.raises(AttributeError):
        law.sdot_blend = 0.5
    with pytest.raises(AttributeError):
        model.f_b_constants = c


@pytest.mark.parametrize("sdot_source", ["difference", "observer"])
def test_resetting_some_batch_laws_equals_resetting_those_scalar_laws(sdot_source):
    """reset(mask) mid-run, on read-only inputs (as the batch env's observation array)."""
    scalar = _laws("remark3", sdot_source)
    batch = BatchFTSMC.from_laws(_laws("remark3", sdot_source))
    x1, x2 = _random_walks(4, 300, N)
    x1.flags.writeable = x2.flags.writeable = False
    mask = np.arange(N) % 2 == 0
    for k in range(len(x1)):
        t = k * DT
        if k == 150:
            batch.reset(mask)
            for i in np.flatnonzero(mask):
                scalar[i].reset()
        u = batch.compute(t, x1[k], x2[k], 0.1, 0.0, 0.0)
        np.testing.assert_array_equal(u, [law.compute(t, x1[k, i], x2[k, i], 0.1, 0.0, 0.0)
                                          for i, law in enumerate(scalar)])
        np.testing.assert_array_equal(batch.internals(),
                                      np.array([law.internals() for law in scalar]).T)


def test_fast_batch_law_is_within_1e9_of_the_scalar_law():
    scalar = _laws("remark3", "model")
    batch = BatchFTSMC.from_laws(_laws("remark3", "model"), exact=False)
    x1, x2 = _random_walks(2, 1500, N)
    worst = 0.0
    for k in range(len(x1)):
        t = k * DT
        u = batch.compute(t, x1[k], x2[k], 0.0, 0.0, 0.0)
        expected = np.array([law.compute(t, x1[k, i], x2[k, i], 0.0, 0.0, 0.0)
                             for i, law in enumerate(scalar)])
        worst = max(worst, float(np.max(np.abs(u - expected) / (1.0 + np.abs(expected)))))
    assert worst <= 1e-9


def _recorded_swingup(duration_s=4.0):
    built = scenarios.build(scenarios.load_scenario("swingup"), duration_s=duration_s)
    return runner.run_closed_loop(built.env, built.controller, built.reference,
                                  state_keys=built.state_keys, duration_s=duration_s)


def _supervisors():
    out = []
    for i in range(N):
        law = LAWS["remark3"](ReducedPendulumModel(), paper_gains("rig").replace(kappa=10.0 + i),
                              dt=DT, u_limit=20.0)
        # Every supervisor constant varies: catch region, energy target and its adaptation (off
        # for one), outer-loop integral (off for one), rail-aware lean (off for one), delay
        # compensation (off for one, different horizons), friction compensation, nominal
        # parameters.
        gains = SupervisorGains(catch_angle_rad=0.25 + 0.05 * i, release_angle_rad=0.6 + 0.05 * i,
                                catch_capture_rad=0.12 + 0.02 * i, catch_cart_m=0.15 + 0.02 * i,
                                energy_margin=0.02 * i, energy_gain=20.0 + 4.0 * i,
                                energy_margin_step=0.0 if i == 1 else 0.02 + 0.02 * i,
                                energy_margin_max=0.1 + 0.05 * i, lean_lag_s=0.1 + 0.05 * i,
                                center_rail_m=0.0 if i == 4 else 0.02 * i,
                                delay_compensation_s=0.0 if i == 5 else 0.002 * i,
                                center_ki_rad_s_m=0.0 if i == 3 else 0.05 + 0.02 * i,
                                cart_friction_n=0.1 * i, cart_damping_ns_m=0.05 * i,
                                cart_feedforward_rad_s=0.0 if i == 2 else 0.2)
        params = CartPoleParameters(cart_mass_kg=1.0 + 0.02 * i, pole_length_m=0.5 - 0.01 * i)
        out.append(SwingUpSupervisor(law, params, gains, dt=DT, force_limit_n=20.0 - i))
    return out


@pytest.mark.parametrize("engine", list(ENGINES))
def test_batch_supervisor_equals_the_scalar_supervisor_bit_for_bit_on_the_same_inputs(
        engine, monkeypatch):
    monkeypatch.setenv("FTSMC_KERNEL", ENGINES[engine])
    rec = _recorded_swingup()
    scalar = _supervisors()
    batch = BatchSwingUp.from_supervisors(_supervisors())
    _assert_engine(engine, batch)
    for k, t in enumerate(rec["t"]):
        state = [rec[c][k] for c in ("theta", "theta_dot", "x", "x_dot")]
        r = (0.0, 0.0, 0.0)
        u = batch.compute_cart_pole(t, *(np.full(N, v) for v in state), *r)
        expected = [s.compute_cart_pole(t, *state, *r) for s in scalar]
        np.testing.assert_array_equal(u, expected)
        np.testing.assert_array_equal(batch.internals(),
                                      np.array([s.internals() for s in scalar]).T)
    np.testing.assert_array_equal(batch.switches, [s.switches for s in scalar])
    # Different catch angles: the instances switched at different steps, some did switch.
    assert batch.switches.min() >= 1 and len({s.law.surface.z for s in scalar}) == N


#: Heterogeneous batches: plant perturbations, every imperfection of the measurement chain,
#: disturbances on every channel, guard limits.
CASES = {
    "paper-track": [
        [],
        ["plant_options.cart_mass_scale=1.3", "plant_options.pole_length_scale=0.8"],
        ["plant_options.theta_noise_std_rad=0.001", "plant_options.theta_dot_noise_std_rad_s=0.01"],
        ["plant_options.measurement_delay_steps=3"],
        ['plant_options.disturbance={kind = "square", amplitude = 0.3}',
         "plant_options.disturbance_pole_torque_nm=0.01"],
        ["gains.kappa=12.0", "gains.c1=0.8", "controller.u_limit=8.0"],
    ],
    "swingup": [
        [],
        ["plant_options.friction_scale=2.0", "plant_options.cart_mass_scale=1.2"],
        ["plant_options.pole_counts_per_rev=4096", "plant_options.cart_counts_per_m=20000.0",
         "plant_options.velocity_from_counts=true"],
        ["plant_options.force_limit_n=15.0", "controller.u_limit=15.0",
         "plant_options.measurement_delay_steps=2", "plant_options.rate_limit_n_per_s=3000.0"],
        ["plant_options.disturbance_cart_force_n=0.5", "plant_options.x_noise_std_m=0.001",
         "plant_options.disturbance_pole_force_n=0.05"],
        # A 1024-count pole through the observer: the quantised angle reads exactly 0 at the
        # top, where the energy target adapts.
        ["plant_options.pole_counts_per_rev=1024", "plant_options.velocity_from_counts=true",
         'plant_options.velocity_estimator="observer"', "plant_options.theta0=1.8",
         "plant_options.cart_friction_n=1.5"],
        ["plant_options.soft_rail_limit_m=0.1"],  # a safety stop during the swing-up
    ],
}


def _builds(name, duration_s):
    base = scenarios.load_scenario(name)
    return [scenarios.build(scenarios.apply_overrides(base, sets), duration_s=duration_s,
                            seed=i) for i, sets in enumerate(CASES[name])]


@pytest.mark.parametrize("engine", list(ENGINES))
@pytest.mark.parametrize("name", list(CASES))
def test_batch_closed_loop_equals_n_scalar_closed_loops_on_mujoco(name, engine, monkeypatch):
    monkeypatch.setenv("FTSMC_KERNEL", ENGINES[engine])
    duration = 3.0
    batched = run_batch(_builds(name, duration), keep_results=True)
    single = [run_single(b, keep_result=True) for b in _builds(name, duration)]
    for i, (a, b) in enumerate(zip(batched, single, strict=True)):
        assert a.error is None and b.error is None, (i, a.error, b.error)
        ra, rb = a.result, b.result
        assert len(ra["t"]) == len(rb["t"]) > 0
        for column in ("theta", "theta_dot", "x", "x_dot", "force_n", "u_raw", "ref", "s",
                       "lumped_disturbance"):
            np.testing.assert_array_equal(ra[column], rb[column], err_msg=f"{i} {column}")
        expected = {k: v for k, v in b.summary.items() if k != "wall_s"}
        got = {k: a.summary[k] for k in expected}
        assert got == expected, i
    if name == "swingup":
        stopped = batched[-1].summary
        assert stopped["stop_reason"].startswith("safe stop: cart at x =")
        assert stopped["steps"] < 3000 and stopped["guard"]["soft_limit_stops"] == 1


def test_run_many_groups_batchable_runs_and_runs_the_others_alone():
    builts = [scenarios.build(scenarios.load_scenario(n), duration_s=0.5)
              for n in ("paper-track", "pendulum", "balance", "paper-track")]
    assert batch_key(builts[1]) is None and batch_key(builts[0]) == batch_key(builts[3])
    assert batch_key(builts[0]) != batch_key(builts[2])
    outcomes = run_many(builts)
    for built, outcome in zip(
            [scenarios.build(scenarios.load_scenario(n), duration_s=0.5)
             for n in ("paper-track", "pendulum", "balance", "paper-track")], outcomes,
            strict=True):
        expected = run_single(built).summary
        assert {k: outcome.summary[k] for k in expected if k != "wall_s"} == \
            {k: v for k, v in expected.items() if k != "wall_s"}


def test_batch_rejects_rigs_with_different_control_periods():
    from ftsmc.envs.batch_mujoco import BatchMujocoCartPendulum
    from ftsmc.envs.mujoco_rig import MujocoCartPendulum

    with pytest.raises(ConfigError, match="control_timestep_s.*0.001.*0.002"):
        BatchMujocoCartPendulum([MujocoCartPendulum(), MujocoCartPendulum(
            control_timestep_s=2e-3)])
    with pytest.raises(ConfigError, match="dt"):
        BatchFTSMC.from_laws([LAWS["remark3"](ReducedPendulumModel(), dt=1e-3),
                              LAWS["remark3"](ReducedPendulumModel(), dt=2e-3)])


def test_the_rig_modules_read_no_other_objects_private_attributes():
    """The batch engine is built from public configs: no ``other._name`` anywhere in the rig's
    modules (``self._name`` and ``cls._name`` are the object's own)."""
    import ast
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    files = ["envs/batch_mujoco.py", "envs/batch_glue.py", "envs/batch_models.py",
             "envs/mujoco_rig.py", "envs/rig_physics.py",
             "envs/rig_options.py", "envs/sensors.py", "envs/safety.py",
             "envs/emulator/physics.py", "ftsmc/bench/batch.py", "ftsmc/bench/mujoco_loop.py",
             "ftsmc/bench/suite.py", "ftsmc/batch.py", "ftsmc/experiment/batch_runner.py"]
    found = []
    for name in files:
        for node in ast.walk(ast.parse((root / name).read_text())):
            if (isinstance(node, ast.Attribute) and node.attr.startswith("_")
                    and not node.attr.startswith("__")
                    and not (isinstance(node.value, ast.Name) and node.value.id in ("self",
                                                                                   "cls"))):
                found.append(f"{name}:{node.lineno} .{node.attr}")
    assert found == []


def test_batch_from_options_equals_the_batch_of_envs():
    from ftsmc.envs.batch_mujoco import BatchMujocoCartPendulum
    from ftsmc.envs.rig_options import MujocoOptions

    kwargs = [dict(theta0=0.2, seed=1, x_noise_std_m=1e-3, rail="unlimited"),
              dict(theta0=-0.1, pole_counts_per_rev=2048, velocity_from_counts=True,
                   rail="unlimited", disturbance_cart_force_n=0.3)]
    a = BatchMujocoCartPendulum.from_options([MujocoOptions.from_kwargs(**k) for k in kwargs])
    b = BatchMujocoCartPendulum([ftsmc.envs.make("mujoco", **k) for k in kwargs])
    runs = []
    for batch in (a, b):
        obs = [batch.reset()["x"]]
        obs += [batch.step(np.array([1.0, -2.0]))["x"] for _ in range(100)]
        runs.append(np.array(obs))
    np.testing.assert_array_equal(runs[0], runs[1])
    assert runs[0][-1, 0] > runs[0][0, 0] and runs[0][-1, 1] < runs[0][0, 1]


def test_exact_tanh_is_pythons_bit_for_bit_over_every_branch_and_edge():
    """:class:`ftsmc.elementary.Exact`'s tanh (the library's algorithm on numpy's expm1 where
    the import-time probe allows it, else element by element) equals ``math.tanh`` on a million
    arguments drawn over every branch, subnormals, the edges of the branches and infinities."""
    from ftsmc.elementary import Exact

    rng = np.random.default_rng(11)
    magnitudes = np.concatenate([
        rng.uniform(0.0, 30.0, 400_000), np.abs(rng.normal(0.0, 2.0, 300_000)),
        10.0 ** rng.uniform(-324.0, 308.0, 300_000),
        [0.0, 5e-324, 2.0**-55, 1.0, np.nextafter(1.0, 0.0), np.nextafter(1.0, 2.0), 22.0,
         np.nextafter(22.0, 0.0), 1.7976931348623157e308, math.inf]])
    x = np.concatenate([magnitudes, -magnitudes]).reshape(2, -1)
    got = Exact.tanh(x)
    expected = np.array([math.tanh(v) for v in x.ravel().tolist()]).reshape(x.shape)
    np.testing.assert_array_equal(got, expected)
    np.testing.assert_array_equal(np.signbit(got), np.signbit(expected))  # -0.0 stays -0.0
    assert np.isnan(Exact.tanh(np.array([math.nan]))).all()


@pytest.mark.parametrize("path", ["numpy", "complex", "python"])
def test_exact_tanh_is_pythons_on_each_of_its_paths(monkeypatch, path):
    """Each of Exact's three ways to tanh (numpy's real expm1, its complex expm1, Python's
    math.tanh per element) gives math.tanh's bits, where this machine's probe admits it."""
    import ftsmc.elementary as elementary

    if path == "numpy" and not elementary.LIBM_TANH_BY_EXPM1:
        pytest.skip("numpy's real expm1 is vector code here")
    if path == "complex" and not elementary._tanh_by_complex_expm1_is_exact():
        pytest.skip("numpy's complex expm1 is not the C library's here")
    monkeypatch.setattr(elementary, "LIBM_TANH_BY_EXPM1", path == "numpy")
    monkeypatch.setattr(elementary, "LIBM_TANH_BY_COMPLEX_EXPM1", path == "complex")
    rng = np.random.default_rng(12)
    magnitudes = np.concatenate([rng.uniform(0.0, 30.0, 50_000),
                                 10.0 ** rng.uniform(-324.0, 308.0, 50_000),
                                 [0.0, 5e-324, 2.0**-55, 1.0, np.nextafter(1.0, 0.0), 22.0,
                                  np.nextafter(22.0, 0.0), 1.7976931348623157e308, math.inf]])
    x = np.concatenate([magnitudes, -magnitudes])
    got = elementary.Exact.tanh(x)
    expected = np.array([math.tanh(v) for v in x.tolist()])
    np.testing.assert_array_equal(got, expected)
    np.testing.assert_array_equal(np.signbit(got), np.signbit(expected))


def test_exact_power_is_pythons_bit_for_bit_with_overflow_as_inf():
    """:class:`ftsmc.elementary.Exact`'s power (numpy's float_power where the probe admits it:
    the C library's pow per element) equals ``float.__pow__`` on the law's arguments (bases
    >= 0 or nan, positive exponents and 2.0) over 300,000 draws, zero, subnormals, 1, inf and
    nan; where Python raises on an overflow it gives inf."""
    from ftsmc.elementary import Exact

    rng = np.random.default_rng(13)
    bases = np.concatenate([rng.uniform(0.0, 5.0, 100_000), 10.0 ** rng.uniform(-324.0, 308.0,
                                                                                 100_000),
                            np.abs(rng.normal(0.0, 1.0, 100_000)),
                            [0.0, 5e-324, 1.0, 1e300, math.inf, math.nan]])
    exponents = np.concatenate([rng.uniform(0.01, 3.0, 200_000), np.full(100_000, 2.0),
                                [0.3, 1.5, 2.0, 2.0, 0.5, 0.7]])
    with np.errstate(over="ignore"):
        got = Exact.power(bases, exponents)

    def python_pow(a, b):
        try:
            return a**b
        except OverflowError:
            return math.inf

    expected = np.array([python_pow(a, b) for a, b in zip(bases.tolist(), exponents.tolist(),
                                                           strict=True)])
    np.testing.assert_array_equal(got, expected)
    assert got[-3] == math.inf  # 1e300 ** 2: Python raises, the law gets inf


def test_a_mujoco_warning_ends_only_its_rig_with_the_single_envs_message(tmp_path, monkeypatch):
    """A command MuJoCo cannot integrate (1e300 N on an unlimited rig) raises
    ``MujocoWarningError`` in the single env; in the batch it ends that rig with the same
    message, at the same step, and the other rigs run on unchanged."""
    from ftsmc.envs.batch_mujoco import BatchMujocoCartPendulum
    from ftsmc.envs.mujoco_rig import MujocoWarningError

    monkeypatch.chdir(tmp_path)  # MuJoCo logs the warning to ./MUJOCO_LOG.TXT
    envs = [b.env for b in _builds("paper-track", 0.02)[:3]]
    batch = BatchMujocoCartPendulum(envs)
    batch.reset()
    kick = np.array([0.0, 1e300, 0.0])
    for k in range(10):
        batch.step(kick if k == 2 else np.zeros(3))
    single = _builds("paper-track", 0.02)[1].env
    single.reset()
    with pytest.raises(MujocoWarningError) as raised:
        for k in range(10):
            single.step(1e300 if k == 2 else 0.0)
    assert batch.error[1] == str(raised.value)
    assert "mjWARN_BADQACC" in batch.error[1]
    assert batch.error[0] is None and batch.error[2] is None
    np.testing.assert_array_equal(batch.active, [True, False, True])
    np.testing.assert_array_equal(batch.steps, [10, 2, 10])
    calm = _builds("paper-track", 0.02)[0].env
    calm.reset()
    for _ in range(10):
        timestep = calm.step(0.0)
    assert batch.observation()["theta"][0] == timestep.observation["theta"]


def test_the_batch_times_its_physics_inside_the_loop_it_runs():
    """``timing["physics_s"]``: the wall time of MuJoCo's batched step within the loop (the
    bench's physics share), positive, below the loop's own time, and zero again after reset."""
    timing: dict = {}
    run_batch(_builds("paper-track", 0.2), timing=timing)
    assert 0.0 < timing["physics_s"] < timing["loop_s"]
    from ftsmc.envs.batch_mujoco import BatchMujocoCartPendulum

    batch = BatchMujocoCartPendulum([b.env for b in _builds("paper-track", 0.2)[:2]])
    batch.reset()
    batch.step(np.zeros(2))
    assert batch.physics_time_s > 0.0
    batch.reset()
    assert batch.physics_time_s == 0.0


def test_the_batch_gives_only_the_differing_model_fields_per_rig():
    # A mass sweep differs in the masses, inertias and MuJoCo's constants derived from them;
    # those become per-simulation values and everything else is the one shared model. The
    # closed-loop test above pins that the states stay bit for bit each rig's own.
    from ftsmc.envs.batch_mujoco import BatchMujocoCartPendulum

    same = BatchMujocoCartPendulum([ftsmc.envs.make("mujoco", rail="unlimited", seed=i)
                                    for i in range(3)])
    assert same.per_rig_fields == ()
    swept = BatchMujocoCartPendulum([ftsmc.envs.make("mujoco", rail="unlimited",
                                                     cart_mass_scale=s)
                                     for s in (0.9, 1.0, 1.1)])
    assert {"body_mass", "body_inertia", "body_subtreemass"} <= set(swept.per_rig_fields)
    assert not any(f.startswith(("geom_", "opt.", "jnt_")) for f in swept.per_rig_fields)
    longer = BatchMujocoCartPendulum([ftsmc.envs.make("mujoco", rail="unlimited",
                                                      pole_length_scale=s) for s in (1.0, 0.8)])
    assert {"body_ipos", "geom_size"} <= set(longer.per_rig_fields)

"""Each FTSMC law is written once (ftsmc/ftsmc_step.py): the scalar law runs its float copy
(ftsmc/scalar_form.py inlines the namespace calls), the batch runs it on arrays. The float copy
computes exactly what the function as written computes with ftsmc.law_ops.SCALAR, and the
batch at N = 1 exactly what the scalar law computes."""

import ast
import math

import numpy as np
import pytest

from ftsmc import ftsmc_step as written_once
from ftsmc import ftsmc_step_floats, swingup_step
from ftsmc.array_ops import ArrayOps
from ftsmc.batch import BatchFTSMC
from ftsmc.gains import paper_gains
from ftsmc.law_ops import SCALAR
from ftsmc.laws import LAWS
from ftsmc.models import ReducedPendulumModel
from ftsmc.scalar_form import float_module_source, specialise_for_floats

DT = 1e-3
#: The float copy the laws run: the committed file, written by scripts/write_float_steps.py.
FLOAT_STEP = ftsmc_step_floats.ftsmc_step


def _law(name, sdot_source, u_limit, power_term=None):
    options = {} if power_term is None else {"power_term": power_term}
    return LAWS[name](ReducedPendulumModel(), paper_gains("pendulum"), dt=DT, u_limit=u_limit,
                      sdot_source=sdot_source, **options)


def _same(a, b):
    """Bit for bit, nan equal to nan."""
    return np.array_equal(np.asarray(a, dtype=float), np.asarray(b, dtype=float), equal_nan=True)


@pytest.mark.parametrize("u_limit", [math.inf, 4.0])
@pytest.mark.parametrize("sdot_source", ["model", "difference", "observer"])
@pytest.mark.parametrize("name,power_term", [("thm2", None), ("thm3", None), ("thm4", None),
                                             ("remark3", "tanh"), ("remark3", "sgn")])
def test_the_float_copy_is_the_function_as_written_bit_for_bit(name, power_term, sdot_source,
                                                               u_limit):
    law = _law(name, sdot_source, u_limit, power_term)
    k = law.law_constants()
    rng = np.random.default_rng(7)
    state_fast = state_written = (0.0, law.chi_hat, law.phi_hat, math.nan, math.nan, 0.0, 0.0)
    clamped = 0
    # Angles across the whole circle (|b| floored near pi/2), large and tiny errors (both
    # branches of Eq. 5), and exact zeros (sgn(0) = 0).
    for step, (x1, x2) in enumerate(rng.uniform(-3.2, 3.2, (600, 2)).tolist()):
        if step % 50 == 0:
            x1, x2 = 0.1, 0.0
        t = step * DT
        fast = FLOAT_STEP(SCALAR, k, state_fast, t, x1, x2, 0.1, 0.0, 0.0)
        written = written_once.ftsmc_step(SCALAR, k, state_written, t, x1, x2, 0.1, 0.0, 0.0)
        assert _same(fast[0], written[0]) and fast[1] == written[1] and fast[2] == written[2]
        assert _same(fast[3], written[3]) and _same(fast[4], written[4])
        state_fast, state_written = fast[3], written[3]
        clamped += bool(fast[1])
    assert (clamped > 0) == math.isfinite(u_limit)


def test_an_overflowing_power_gives_inf_as_written_not_an_error():
    law = _law("remark3", "observer", math.inf)
    k = law.law_constants()
    state = (0.0, law.chi_hat, law.phi_hat, math.nan, math.nan, 0.0, 0.0)
    with pytest.raises(OverflowError):  # the float copy's a ** p
        FLOAT_STEP(SCALAR, k, state, 0.0, 0.1, 1e300, 0.0, 0.0, 0.0)
    written = written_once.ftsmc_step(SCALAR, k, state, 0.0, 0.1, 1e300, 0.0, 0.0, 0.0)
    u = law.compute(0.0, 0.1, 1e300, 0.0, 0.0, 0.0)  # falls back to the function as written
    assert _same(u, written[0]) and not math.isfinite(u)
    assert _same(law.internals(), written[4])


@pytest.mark.parametrize("exact", [True, False])
def test_the_array_namespace_takes_the_float_namespace_s_branches(exact):
    xp = ArrayOps(exact)
    v = np.array([-2.0, -0.0, 0.0, 3.0, math.nan])
    assert _same(xp.where(v > 0.0, 1.0, -1.0), [SCALAR.where(x > 0.0, 1.0, -1.0) for x in v])
    assert _same(xp.sign(v), [SCALAR.sign(x) for x in v])
    assert _same(xp.clip(v, -1.0, 1.0), [SCALAR.clip(x, -1.0, 1.0) for x in v])
    assert not xp.all(v == v) and xp.all(v == v + 0.0 * v) == SCALAR.all(math.nan == math.nan)
    assert xp.count(v > 0.0) == 1 == SCALAR.count(3.0 > 0.0)
    a, p = np.array([0.5, 2.0, 1e200]), np.array([0.7, 1.5, 2.0])
    expected = [SCALAR.power(x, y) for x, y in zip(a.tolist(), p.tolist(), strict=True)]
    assert _same(xp.pow3(a, p, a, p, a, p)[2], expected)
    if exact:
        assert _same(xp.tanh_n(v, v)[1], [math.tanh(x) for x in v])


@pytest.mark.parametrize("name", list(LAWS))
def test_the_batch_at_n_1_is_the_scalar_law(name):
    scalar = _law(name, "observer", 5.0)
    batch = BatchFTSMC.from_laws([_law(name, "observer", 5.0)])
    rng = np.random.default_rng(3)
    for step, (x1, x2) in enumerate(rng.uniform(-1.0, 1.0, (500, 2)).tolist()):
        t = step * DT
        u = batch.compute(t, [x1], [x2], 0.1, 0.0, 0.0)
        assert _same(u, [scalar.compute(t, x1, x2, 0.1, 0.0, 0.0)])
        assert _same(batch.internals()[:, 0], scalar.internals())
    assert (batch.chi_hat[0], batch.phi_hat[0], batch.z[0]) == (scalar.chi_hat, scalar.phi_hat,
                                                                 scalar.surface.z)


def test_the_supervisor_s_float_copy_is_its_function_as_written_bit_for_bit():
    """Along a swing-up (swing, catch, balance with delay prediction and the outer loop), the
    supervisor's float copy and its step as written with SCALAR, each around its own inner
    law, give the same forces, internals and modes."""
    from ftsmc import swingup_step
    from ftsmc.experiment import runner, scenarios

    built = scenarios.build(scenarios.load_scenario("swingup"), duration_s=4.0, seed=0)
    result = runner.run_closed_loop(built.env, built.controller, built.reference,
                                    state_keys=built.state_keys, duration_s=4.0,
                                    nominal_model=built.nominal_model)
    rows = np.column_stack([result[c] for c in ("t", "theta", "theta_dot", "x", "x_dot",
                                                "ref", "ref_dot", "ref_ddot")]).tolist()
    fast = scenarios.build(scenarios.load_scenario("swingup"), duration_s=4.0, seed=0).controller
    written = scenarios.build(scenarios.load_scenario("swingup"), duration_s=4.0,
                              seed=0).controller
    k = written.supervisor_constants()
    state = (0, 0, 0.0, 0.0, 0.0, 0.0, 0.0, (0.0,) * written.prediction_steps,
             written.gains.energy_margin, False, math.pi, 0.0)

    class Inner:  # the written step's own inner law, reset and stepped as the supervisor's
        def reset_where(self, mask):
            written.law.reset()

        def step_where(self, mask, *args):
            return written.law.compute(*args), written.law.internals()

    fast.reset()
    written.reset()
    modes = set()
    for row in rows:
        u = fast.compute_cart_pole(*row)
        u_w, _, state, signals, law_internals = swingup_step.supervisor_step(
            SCALAR, k, state, Inner(), *row)
        assert _same(u, u_w) and fast.mode == state[0]
        assert _same(fast.internals()[1:4], signals)
        if law_internals is not None:
            assert _same(fast.internals()[4:], law_internals)
        modes.add(state[0])
    assert modes == {0, 1} and fast.switches == state[1] >= 1


@pytest.mark.parametrize("module", [written_once, swingup_step], ids=lambda m: m.__name__)
def test_the_committed_float_copies_are_the_sources_compiled_now(module):
    """No process parses and compiles the float copies (64 ms a process, measured under load):
    they are files, written from the steps' sources, and never stale."""
    path = module.__file__.replace(".py", "_floats.py")
    with open(path, encoding="utf-8") as f:
        committed = f.read()
    # As syntax trees: another Python's ast.unparse may lay the same code out otherwise.
    assert ast.dump(ast.parse(committed)) == ast.dump(ast.parse(float_module_source(module))), (
        f"{path} is stale: run python scripts/write_float_steps.py")
    # The file's functions are the ones the import-time compilation gives, on the same inputs.
    name = "ftsmc_step" if module is written_once else "supervisor_step"
    compiled = specialise_for_floats(module, (name,))[name]
    generated = getattr(ftsmc_step_floats if module is written_once else
                        __import__("ftsmc.swingup_step_floats", fromlist=["x"]), name)
    assert compiled.__code__.co_code == generated.__code__.co_code


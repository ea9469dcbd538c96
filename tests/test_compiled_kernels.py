"""The compiled law steps (ftsmc.compiled): the law written once, traced and compiled, gives the
numpy batch's floats bit for bit (every law, sdot source and limit; the swing-up supervisor
with its law through catches and releases), falls back to numpy with its reason where it
cannot be had, and is compiled once per source."""

import math

import numpy as np
import pytest
from law_cases import varied_laws

from ftsmc.batch import BatchFTSMC
from ftsmc.batch_swingup import BatchSwingUp
from ftsmc.compiled import build, kernel_or_reason
from ftsmc.compiled.c_source import c_source
from ftsmc.compiled.law_kernel import LawKernel
from ftsmc.compiled.trace import Trace, TraceError, TraceOps
from ftsmc.ftsmc_step import ftsmc_step
from ftsmc.gains import paper_gains
from ftsmc.laws import LAWS
from ftsmc.models import CartPoleParameters, ReducedPendulumModel, VanDerPolModel
from ftsmc.swingup import SupervisorGains, SwingUpSupervisor

N = 8
DT = 1e-3


def _bits(a) -> np.ndarray:
    """An array's exact content: floats as their 64 bits (nan payloads and signed zeros
    included), anything else as it is."""
    a = np.asarray(a)
    return a.view(np.int64) if a.dtype == np.float64 else a


def _assert_same_bits(expected, got, what):
    expected = np.broadcast_to(np.asarray(expected, dtype=np.asarray(got).dtype), np.shape(got))
    assert np.array_equal(_bits(np.ascontiguousarray(expected)), _bits(got)), what


def _laws(name, sdot_source):
    """N scalar laws with different nominal models, gains and limits (two of them clamp)."""
    return varied_laws(name, sdot_source, N, DT)


def _inputs(seed, steps):
    """Random walks with, every 97 periods, the floats that have branches of their own: nan,
    +-inf, +-0, a huge and a subnormal value."""
    rng = np.random.default_rng(seed)
    x1 = 0.4 + np.cumsum(rng.normal(0.0, 0.02, (steps, N)), axis=0)
    x2 = np.cumsum(rng.normal(0.0, 0.3, (steps, N)), axis=0)
    edges = [math.nan, math.inf, -math.inf, 0.0, -0.0, 1e300, 5e-324, -1e-310]
    for k in range(0, steps, 97):
        x1[k] = edges
        x2[k] = edges[::-1]
    return x1, x2


@pytest.mark.parametrize("sdot_source", ["model", "difference", "observer"])
@pytest.mark.parametrize("name", list(LAWS))
def test_the_compiled_law_step_is_the_numpy_step_bit_for_bit(name, sdot_source):
    batch = BatchFTSMC.from_laws(_laws(name, sdot_source))
    kernel = LawKernel(batch.constants, batch.n)
    x1, x2 = _inputs(7, 600)
    state_np = state_c = batch._state
    saturated = 0
    for k in range(len(x1)):
        t = k * DT
        r, rd, rdd = 0.5 * math.sin(t), 0.5 * math.cos(t), -0.5 * math.sin(t)
        with np.errstate(all="ignore"):
            expected = ftsmc_step(batch._xp, batch.constants, state_np, t, x1[k], x2[k], r, rd,
                                  rdd)
        got = kernel.step(t, x1[k], x2[k], r, rd, rdd, state_c)
        for what, e, g in (("u", expected[0], got[0]), ("saturated", expected[1], got[1]),
                           ("floored", expected[2], got[2])):
            _assert_same_bits(e, g, f"{what} at period {k}")
        for i, (e, g) in enumerate(zip(expected[3], got[3], strict=True)):
            _assert_same_bits(e, g, f"state {i} at period {k}")
        for i, (e, g) in enumerate(zip(expected[4], got[4], strict=True)):
            _assert_same_bits(e, g, f"internal {i} at period {k}")
        saturated += int(np.count_nonzero(got[1]))
        state_np, state_c = expected[3], got[3]
    if any(math.isfinite(law.u_limit) for law in batch.laws):
        assert saturated > 0  # the clamp and the held integration were exercised


def _supervisors(seed):
    rng = np.random.default_rng(seed)
    sups = []
    for i in range(N):
        params = CartPoleParameters(cart_mass_kg=1.0 + 0.05 * i)
        law = LAWS["remark3"](ReducedPendulumModel(params), paper_gains("pendulum"), dt=DT,
                              u_limit=20.0, sdot_source="observer")
        gains = SupervisorGains(delay_compensation_s=int(rng.integers(0, 6)) * DT,
                                cart_friction_n=float(rng.uniform(0.0, 1.0)))
        sups.append(SwingUpSupervisor(law, params, gains=gains, force_limit_n=20.0))
    return sups


def _plant_step(u, th, thd, x, xd):
    """A crude cart-pole (explicit Euler), so that the instances swing, catch and fall."""
    acc = np.clip(u, -20.0, 20.0)
    xd = xd + DT * acc
    thd = thd + DT * (14.7 * np.sin(th) - 1.5 * np.cos(th) * acc)
    return th + DT * thd, thd, x + DT * xd, xd


def test_the_compiled_supervisor_step_is_the_numpy_step_bit_for_bit(monkeypatch):
    compiled = BatchSwingUp(_supervisors(3))
    assert compiled.kernel is not None, compiled.kernel_status
    monkeypatch.setenv("FTSMC_KERNEL", "0")
    plain = BatchSwingUp(_supervisors(3))
    assert plain.kernel is None and "FTSMC_KERNEL=0" in plain.kernel_status
    rng = np.random.default_rng(5)
    th, thd = rng.uniform(-math.pi, 2 * math.pi, N), rng.normal(0.0, 3.0, N)
    x, xd = rng.normal(0.0, 0.1, N), rng.normal(0.0, 0.3, N)
    modes = set()
    for k in range(2500):
        if k % 400 == 0:  # half of them near upright: catches, balance, releases
            th[: N // 2], thd[: N // 2] = rng.normal(0.0, 0.05, N // 2), 0.0
        if k == 1234:
            th[0], x[1] = math.nan, math.inf
        u_plain = plain.compute_cart_pole(k * DT, th, thd, x, xd, 0.0, 0.0, 0.0)
        u = compiled.compute_cart_pole(k * DT, th, thd, x, xd, 0.0, 0.0, 0.0)
        _assert_same_bits(u_plain, u, f"u at period {k}")
        _assert_same_bits(plain.internals(), compiled.internals(), f"internals at {k}")
        _assert_same_bits(plain.saturated, compiled.saturated, f"saturated at {k}")
        for i, (a, b) in enumerate(zip(plain._state, compiled._state, strict=True)):
            for j, (e, g) in enumerate(zip(*((a, b) if isinstance(a, tuple) else ((a,), (b,))),
                                           strict=True)):
                assert np.asarray(e).dtype == np.asarray(g).dtype
                _assert_same_bits(e, g, f"supervisor state {i}.{j} at {k}")
        for i, (e, g) in enumerate(zip(plain.law._state, compiled.law._state, strict=True)):
            _assert_same_bits(e, g, f"law state {i} at {k}")
        _assert_same_bits(plain.law.b_guard_count, compiled.law.b_guard_count, "guard count")
        _assert_same_bits(plain.law.saturated, compiled.law.saturated, "law saturated")
        _assert_same_bits(plain.law.internals(), compiled.law.internals(), "law internals")
        modes.update(compiled.mode.tolist())
        th, thd, x, xd = _plant_step(u, th, thd, x, xd)
    assert modes == {0, 1}
    assert int(compiled.switches.sum()) >= N  # catches and releases happened
    # A reset between periods (the state no longer the kernel's own output) is read afresh.
    compiled.reset()
    plain.reset()
    _assert_same_bits(plain.compute_cart_pole(0.0, th, thd, x, xd, 0.1, 0.0, 0.0),
                      compiled.compute_cart_pole(0.0, th, thd, x, xd, 0.1, 0.0, 0.0), "reset")


def test_a_partial_reset_and_an_active_mask_are_read_afresh_by_the_compiled_law(monkeypatch):
    compiled = BatchFTSMC.from_laws(_laws("remark3", "observer"))
    assert compiled.kernel is not None, compiled.kernel_status  # built at first use: now
    monkeypatch.setenv("FTSMC_KERNEL", "0")
    plain = BatchFTSMC.from_laws(_laws("remark3", "observer"))
    x1, x2 = _inputs(11, 300)
    for k in range(len(x1)):
        active = None if k % 5 else (np.arange(N) % 2 == 0)
        if k % 37 == 0:
            mask = np.arange(N) < 3
            compiled.reset(mask)
            plain.reset(mask)
        e = plain.compute(k * DT, x1[k], x2[k], 0.1, 0.0, 0.0, active=active)
        g = compiled.compute(k * DT, x1[k], x2[k], 0.1, 0.0, 0.0, active=active)
        _assert_same_bits(e, g, f"u at {k}")
        _assert_same_bits(plain.internals(), compiled.internals(), f"internals at {k}")
        _assert_same_bits(plain.b_guard_count, compiled.b_guard_count, f"guard at {k}")
    assert compiled.kernel is not None and plain.kernel is None


def test_where_there_is_no_kernel_the_numpy_step_runs_and_says_why(monkeypatch, tmp_path):
    monkeypatch.setenv("FTSMC_KERNEL_CACHE", str(tmp_path / "cache"))
    monkeypatch.setenv("CC", "no-such-compiler-here")
    monkeypatch.setattr(build, "_LOADED", {})
    batch = BatchFTSMC.from_laws(_laws("thm3", "model"))
    u = batch.compute(0.0, np.full(N, 0.3), np.zeros(N), 0.0, 0.0, 0.0)
    assert batch.kernel is None
    assert batch.kernel_status == ("KernelUnavailable: no C compiler: 'no-such-compiler-here' "
                                   "is not on PATH (set CC)")
    assert np.isfinite(u).all()
    # A compiler that fails: its message is the reason, and nothing is left in the cache.
    monkeypatch.setenv("CC", "false")
    kernel, status = kernel_or_reason(LawKernel, batch.constants, batch.n)
    assert kernel is None and status.startswith("KernelUnavailable: ") and "exit 1" in status
    assert [p.name for p in (tmp_path / "cache").iterdir()] == []
    # exact=False keeps numpy's SIMD functions: no kernel, by definition
    fast = BatchFTSMC.from_laws(_laws("thm3", "model"), exact=False)
    assert fast.kernel is None and "exact=False" in fast.kernel_status


def test_a_model_that_cannot_be_traced_keeps_the_numpy_step():
    laws = [LAWS["thm3"](VanDerPolModel(), paper_gains("vdp"), dt=DT) for _ in range(3)]
    batch = BatchFTSMC.from_laws(laws)
    assert batch.kernel is None
    assert batch.kernel_status.startswith("TraceError: ")


def test_a_python_branch_on_a_traced_value_is_refused_with_the_reason():
    trace = Trace(4)
    v = trace.argument("x")
    with pytest.raises(TraceError, match="a Python branch on a traced value"):
        bool(v > 0.0)
    with pytest.raises(TraceError, match=r"an array of shape \(3,\), not \(4,\)"):
        _ = v + np.zeros(3)


def test_a_compiled_source_is_compiled_once_and_then_loaded_from_the_cache(monkeypatch,
                                                                            tmp_path):
    monkeypatch.setenv("FTSMC_KERNEL_CACHE", str(tmp_path))
    monkeypatch.setattr(build, "_LOADED", {})
    trace = Trace(3)
    x = trace.argument("x")
    source = c_source(trace, [TraceOps.tanh(x) * 2.0], [x > 0.0])
    build.load_library(source)
    (library,) = tmp_path.glob("kernel-*.so")
    stamp = library.stat().st_mtime_ns
    monkeypatch.setattr(build, "_LOADED", {})  # as a fresh process

    def no_compiler(*args):
        raise AssertionError("compiled again")

    monkeypatch.setattr(build, "_compile", no_compiler)
    build.load_library(source)
    assert library.stat().st_mtime_ns == stamp


def test_an_expensive_side_of_a_where_is_computed_only_where_it_is_kept():
    """The guard: the tanh and pow of the kept side of ``where(c, ...)`` sit inside ``if``;
    the values are those of computing both sides (numpy's)."""
    n = 64
    rng = np.random.default_rng(2)
    a, c = rng.normal(size=n), rng.normal(size=n)
    trace = Trace(n)
    x, cond = trace.argument("x"), trace.argument("c")
    ops = TraceOps()
    expensive = ops.power(ops.abs(ops.tanh(x * 3.0) + ops.cosh(x)), 0.7) * ops.sin(x)
    out = ops.where(cond > 0.0, expensive, x)
    source = c_source(trace, [out], [])
    assert "if (" in source and source.index("if (") < source.index("tanh(")
    from ftsmc.compiled.kernel import CompiledStep

    step = CompiledStep(trace, [out], [], feedback=[])
    step.set_argument(0, a)
    step.set_argument(1, c)
    got, _ = step.call()
    want = [abs(math.tanh(v * 3.0) + math.cosh(v)) ** 0.7 * math.sin(v) if w > 0.0 else v
            for v, w in zip(a.tolist(), c.tolist(), strict=True)]
    _assert_same_bits(want, got[0], "where")


def test_outputs_a_caller_keeps_are_never_written_again_and_free_blocks_are_reused():
    batch = BatchFTSMC.from_laws(_laws("remark3", "observer"))
    x1, x2 = _inputs(13, 200)
    kept, copies = [], []
    for k in range(len(x1)):
        u = batch.compute(k * DT, x1[k], x2[k], 0.0, 0.0, 0.0)
        if k % 50 == 0:  # a caller that keeps some periods' commands and state
            kept.append((u, batch.z, batch.internals()))
            copies.append(tuple(a.copy() for a in kept[-1]))
    for held, copy in zip(kept, copies, strict=True):
        for a, b in zip(held, copy, strict=True):
            _assert_same_bits(b, a, "a kept output")
    # 320 more periods (ten blocks of 32) that nobody keeps: from the third block on, the
    # block before the last is free at every switch and is taken again
    compiled = batch.kernel.compiled
    before = compiled.reused
    for k in range(320):
        batch.compute(k * DT, x1[k % len(x1)], x2[k % len(x2)], 0.0, 0.0, 0.0)
    assert compiled.reused - before >= 8

"""One guard on every path (docs/guard.md): the raw action is checked before any conversion.

A table of bad actions (complex, strings, bytes, bools, masked, object and other arrays, wrong
shapes, non-finite and overflowing numbers, foreign objects) is sent down every path an action
can take to an actuator: the analytic plants (Van der Pol, pendulum), the MuJoCo rig, the
Gymnasium env on MuJoCo (also with ``normalized_action``), the Gymnasium env on the hardware
backend and ``ftsmc.envs.make("hardware")``, both against the real device emulator (lockstep, a
real pty). On every path each value is refused with the same error type and the very same
message, nothing of it is applied (the emulator's record shows only zero commands), and the
plant then stays stopped until an explicit ``reset()`` (the hardware is never re-armed and never
homed by ``step()``). Valid actions of every accepted type pass with exactly their float value.
"""

from __future__ import annotations

import array
import math
import re
import tempfile
import warnings
from decimal import Decimal
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest

import ftsmc.envs
import ftsmc.envs.gym_env as gym_env
from ftsmc.envs.safety import (
    ActionShapeError,
    PlantStoppedError,
    UnsafeCommandError,
    command_array,
    command_from_action,
    nonfinite_refusal,
)


class FloatOnly:
    """A torch-like scalar: offers ``__float__`` and nothing else."""

    def __float__(self):
        return 5.0

    def __repr__(self):
        return "FloatOnly()"


class ArrayOf:
    """An array-like whose ``__array__`` returns ``value`` (numpy would convert it)."""

    def __init__(self, value):
        self.value = value

    def __array__(self, dtype=None, copy=None):
        return np.asarray(self.value, dtype=dtype)

    def __repr__(self):
        return f"ArrayOf({self.value!r})"


class BadRepr:
    """A value whose ``__repr__`` raises: the refusal must still be one clear line."""

    def __repr__(self):
        raise RuntimeError("no repr")


def _matrix():
    with warnings.catch_warnings():  # numpy discourages np.matrix; a caller may still pass one
        warnings.simplefilter("ignore", PendingDeprecationWarning)
        return np.matrix([[5.0]])


def _masked(mask):
    return np.ma.masked_array([5.0], mask=mask)


#: (id, value) of every action that must be refused on every path. The non-finite ones are
#: refused by the guard (``nonfinite="raise"``, the default of every plant here).
BAD_ACTIONS = [
    ("complex-15+15j", 15 + 15j), ("complex-19j", 19j), ("complex-1+0j", 1 + 0j),
    ("np.complex128", np.complex128(19j)), ("np.complex64-real", np.complex64(1 + 0j)),
    ("array-15+15j", np.array([15 + 15j])), ("array-19j", np.array([19j])),
    ("array-1+0j", np.array([1 + 0j])), ("list-complex", [15 + 15j]), ("tuple-19j", (19j,)),
    ("str-5", "5"), ("str-1e400", "1e400"), ("str-nan", "nan"), ("str-empty", ""),
    ("bytes-5", b"5"), ("bytearray-5", bytearray(b"5")), ("np.str_", np.str_("5")),
    ("np.bytes_", np.bytes_(b"5")), ("array-str", np.array(["5"])),
    ("array-bytes", np.array([b"5"])), ("list-str", ["5"]),
    ("True", True), ("False", False), ("np.True_", np.True_), ("np.False_", np.False_),
    ("array-bool", np.array([True])), ("list-bool", [True]),
    ("masked-element", _masked([True])), ("masked-nothing", _masked([False])),
    ("masked-nomask", np.ma.masked_array([5.0])), ("np.ma.masked", np.ma.masked),
    ("array-object-int", np.array([5], dtype=object)),
    ("array-object-float", np.array([5.0], dtype=object)),
    ("array-structured", np.array([(5.0,)], dtype=[("f", "f8")])),
    ("array-timedelta", np.array([5], dtype="m8[s]")), ("np.timedelta64", np.timedelta64(5, "s")),
    ("np.datetime64", np.datetime64("2020-01-01")),
    ("None", None), ("list-None", [None]), ("list-empty", []), ("tuple-empty", ()),
    ("list-two", [1, 2]), ("tuple-two", (1.0, 2.0)), ("list-nested", [[5.0]]),
    ("list-of-array", [np.array([5.0])]), ("array-empty", np.array([])),
    ("array-two", np.array([1.0, 2.0])), ("array-2d", np.array([[5.0]])),
    ("array-0d", np.array(5.0)), ("matrix", _matrix()),
    ("Decimal", Decimal("5")), ("int-10**400", 10**400), ("Fraction-10**400", Fraction(10**400)),
    ("longdouble-1e400", np.longdouble("1e400")),
    ("array-longdouble-1e400", np.array([np.longdouble("1e400")])),
    ("float-only-object", FloatOnly()), ("array-like-complex", ArrayOf([15 + 15j])),
    ("array-like-float", ArrayOf([5.0])), ("dict", {"force_n": 5.0}), ("set", {5.0}),
    ("memoryview", memoryview(np.array([5.0]))), ("array.array", array.array("d", [5.0])),
    ("range", range(1)), ("object", object()), ("bad-repr", BadRepr()),
    ("nan", math.nan), ("inf", math.inf), ("-inf", -math.inf), ("1e400", 1e400),
    ("array-nan", np.array([np.nan])), ("array-inf", np.array([np.inf])),
    ("list-nan", [math.nan]), ("np.float16-inf", np.float16("inf")),
    ("np.float16-nan", np.float16("nan")),
    ("array-float16-inf", np.array([np.inf], dtype=np.float16)),
    ("np.float32--inf", np.float32("-inf")),
    ("array-float32-nan", np.array([np.nan], dtype=np.float32)),
    ("array-int-2d", np.array([[1]])),
]
BAD_IDS = [name for name, _ in BAD_ACTIONS]

#: (value, the float it must pass as, bit for bit) of every accepted kind of action.
GOOD_ACTIONS = [
    (1.5, 1.5), (-0.0, -0.0), (5e-324, 5e-324), (3, 3.0), (np.float64(1.5), 1.5),
    (np.float32(0.1), float(np.float32(0.1))), (np.float16(0.1), float(np.float16(0.1))),
    (np.longdouble(0.25), 0.25), (np.int64(-3), -3.0), (np.uint8(7), 7.0),
    (Fraction(1, 3), 1 / 3), (np.array([0.1]), 0.1), (np.array([0.1], dtype=np.float32),
                                                        float(np.float32(0.1))),
    (np.array([2]), 2.0), (np.array([2], dtype=np.uint16), 2.0), ([2.5], 2.5), ((2.5,), 2.5),
    ([np.float64(-1.25)], -1.25), (np.array([1e300]), 1e300),
]


def expected_refusal(value) -> tuple[type, str]:
    """The error type and message every path must raise for ``value``: the check's own, or,
    for a real non-finite value the check passes on, the guard's non-finite refusal."""
    try:
        force = command_from_action(value)
    except UnsafeCommandError as exc:
        return type(exc), str(exc)
    assert not math.isfinite(force), f"{value!r} is not a bad action"
    return UnsafeCommandError, nonfinite_refusal(force)


def test_the_table_is_large_and_every_refusal_is_one_line_naming_value_and_constraint():
    assert len(BAD_ACTIONS) >= 56 and len(set(BAD_IDS)) == len(BAD_IDS)
    for name, value in BAD_ACTIONS:
        kind, message = expected_refusal(value)
        assert issubclass(kind, UnsafeCommandError), name
        assert "\n" not in message and len(message) < 300, name
        assert message.startswith("action ") and message.endswith(
            "(never sent to the actuator)"), name
        assert " refused by the safety guard: " in message, name


def test_refusals_name_the_constraint_they_break():
    assert "not a real number" in expected_refusal(15 + 15j)[1]
    assert "not a real (float or integer) array" in expected_refusal(np.array([15 + 15j]))[1]
    assert "dtype complex128" in expected_refusal(np.array([15 + 15j]))[1]
    assert "masked array, whatever its mask" in expected_refusal(_masked([False]))[1]
    assert "not finite" in expected_refusal(math.nan)[1]
    assert "overflows a float" in expected_refusal(10**400)[1]
    assert "<unprintable> (BadRepr)" in expected_refusal(BadRepr())[1]
    # A wrong shape or length is also a ConfigError naming ``action`` (exit code 2).
    for value in ([1, 2], np.array([1.0, 2.0]), np.array(5.0), [], np.array([[1]])):
        assert expected_refusal(value)[0] is ActionShapeError
    assert "got (2,)" in expected_refusal(np.array([1.0, 2.0]))[1]


@pytest.mark.parametrize(("value", "expected"), GOOD_ACTIONS, ids=repr)
def test_valid_actions_pass_with_exactly_their_value(value, expected):
    force = command_from_action(value)
    assert type(force) is float and force == expected
    assert math.copysign(1.0, force) == math.copysign(1.0, expected)


@pytest.mark.parametrize(("value", "expected"), GOOD_ACTIONS, ids=repr)
def test_valid_actions_drive_the_rig_exactly_as_their_float(value, expected):
    """The check changes no valid value: the same MuJoCo run, bit for bit, as with the float."""
    a, b = ftsmc.envs.make("mujoco"), ftsmc.envs.make("mujoco")
    a.reset()
    b.reset()
    for _ in range(3):
        ta, tb = a.step(value), b.step(expected)
        assert a.mj_data.ctrl[0] == b.mj_data.ctrl[0]
        assert dict(ta.observation) == dict(tb.observation)


# -- the simulated paths ------------------------------------------------------------------------


def _make_vdp():
    return ftsmc.envs.make("vdp")


def _make_pendulum():
    return ftsmc.envs.make("pendulum", force_limit_n=20.0)


def _make_mujoco():
    return ftsmc.envs.make("mujoco")


SIMULATED = {"vdp": _make_vdp, "pendulum": _make_pendulum, "mujoco": _make_mujoco}


@pytest.fixture(scope="module")
def simulated_plants():
    return {name: make() for name, make in SIMULATED.items()}


@pytest.mark.parametrize("path", sorted(SIMULATED))
@pytest.mark.parametrize(("name", "bad"), BAD_ACTIONS, ids=BAD_IDS)
def test_dm_env_plants_refuse_the_raw_action_and_stay_stopped(simulated_plants, path, name,
                                                              bad):
    env = simulated_plants[path]
    kind, message = expected_refusal(bad)
    env.reset()
    before = dict(env.step(np.array([0.5])).observation)
    time, applied = env.time, env.diagnostics()
    with pytest.raises(UnsafeCommandError) as raised:
        env.step(bad)
    assert type(raised.value) is kind and str(raised.value) == message
    # Nothing was integrated or applied: the plant is where the last valid step left it.
    assert env.time == time and env.diagnostics() == applied
    if path == "mujoco":
        assert env.mj_data.ctrl[0] == 0.0
    assert env.stop_reason == message
    for _ in range(2):  # stopped until reset: refused, nothing moves
        with pytest.raises(PlantStoppedError) as stopped:
            env.step(np.array([0.5]))
        assert str(stopped.value) == f"stopped: call reset() before step() (the run ended: " \
                                     f"{message})"
        assert env.time == time
    ts = env.reset()
    assert ts.first() and env.stop_reason is None
    assert dict(env.step(np.array([0.5])).observation) == before  # the same run again


@pytest.fixture(scope="module", params=[False, True], ids=["newtons", "normalized"])
def gym_mujoco(request):
    env = gym_env.CartPoleEnv(normalized_action=request.param)
    yield env, request.param
    env.close()


@pytest.mark.parametrize(("name", "bad"), BAD_ACTIONS, ids=BAD_IDS)
def test_gymnasium_env_on_mujoco_refuses_before_any_conversion(gym_mujoco, name, bad):
    env, normalized = gym_mujoco
    kind, message = expected_refusal(bad)
    if normalized and message.endswith("not finite (never sent to the actuator)"):
        # Checked raw, then scaled by the force limit: nan and inf stay nan and inf.
        message = nonfinite_refusal(command_from_action(bad) * 20.0)
    env.reset(seed=1)
    env.step(np.array([0.2]))
    plant = env.plant
    time, ctrl = plant.time, plant.mj_data.ctrl[0]
    assert ctrl != 0.0
    with pytest.raises(UnsafeCommandError) as raised:
        env.step(bad)
    assert type(raised.value) is kind and str(raised.value) == message
    assert plant.time == time and plant.mj_data.ctrl[0] == 0.0
    with pytest.raises(PlantStoppedError, match=r"^stopped: call reset\(\) before step\(\)"):
        env.step(np.array([0.2]))
    assert plant.time == time


# -- the hardware paths, on the device emulator -------------------------------------------------


def _hardware_options(emu, **options):
    return {"port": emu.link, "arm": True, "calibration": emu.options.calibration_dict(),
            "force_limit_n": 10.0, "initial": "current", "rest_hold_s": 0.05,
            "link_timeout_s": 5.0, **options}


def _host_frames(emu) -> list[tuple]:
    """``(type, command or None)`` of every host frame the device accepted (emulator stopped
    first, so that its record is complete)."""
    emu.stop()
    return [(r["type"], r.get("command")) for r in emu.records() if r["ev"] == "rx"]


def _refuse_every_bad_action(env, step, reset, plant):
    """Reset, one zero step, the bad action, then a further step: for every bad action.
    Returns the failures (empty when every value was refused as on the simulated paths)."""
    failures = []
    for name, bad in BAD_ACTIONS:
        kind, message = expected_refusal(bad)
        reset()
        step(np.zeros(1))
        sent = plant.run_statistics()["hw_commands_sent"]
        try:
            step(bad)
            failures.append(f"{name}: accepted")
            continue
        except UnsafeCommandError as exc:
            if type(exc) is not kind or str(exc) != message:
                failures.append(f"{name}: {type(exc).__name__}: {exc}")
        if plant.run_statistics()["hw_commands_sent"] != sent:
            failures.append(f"{name}: a command was sent")
        if plant.state.value != "configured":
            failures.append(f"{name}: left in state {plant.state.value}")
        try:
            step(np.zeros(1))
            failures.append(f"{name}: step after the refusal ran")
        except PlantStoppedError as exc:
            if str(exc) != f"stopped: call reset() before step() (the run ended: {message})":
                failures.append(f"{name}: {exc}")
        if plant.state.value != "configured":
            failures.append(f"{name}: re-armed by step() (state {plant.state.value})")
    return failures


def _check_only_zero_reached_the_device(emu, resets: int):
    frames = _host_frames(emu)
    commands = [c for t, c in frames if t == "FORCE_COMMAND"]
    assert len(commands) >= 2 * resets and set(commands) == {0}
    # Armed only by the explicit resets: never by a step() after a refusal.
    assert sum(t == "ARM" for t, _ in frames) == resets
    assert emu.stats()["rx_errors"] == 0


@pytest.mark.slow
def test_make_hardware_refuses_every_bad_action_and_only_zero_reaches_the_device(tmp_path):
    from ftsmc.envs.emulator import EmulatorOptions, EmulatorProcess

    with EmulatorProcess(tmp_path / "rig", EmulatorOptions(lockstep=True)) as emu:
        with ftsmc.envs.make("hardware", **_hardware_options(emu)) as env:
            failures = _refuse_every_bad_action(env, env.step, env.reset, env)
        assert failures == []
        _check_only_zero_reached_the_device(emu, len(BAD_ACTIONS))


@pytest.mark.slow
def test_gymnasium_on_hardware_refuses_every_bad_action_and_only_zero_reaches_the_device():
    from ftsmc.envs.emulator import EmulatorOptions, EmulatorProcess

    with tempfile.TemporaryDirectory() as tmp, \
            EmulatorProcess(Path(tmp) / "rig", EmulatorOptions(lockstep=True)) as emu:
        env = gym_env.CartPoleEnv(backend="hardware", duration_s=60.0,
                                  plant_options=_hardware_options(emu))
        try:
            failures = _refuse_every_bad_action(env, env.step, env.reset, env.plant)
        finally:
            env.close()
        assert failures == []
        _check_only_zero_reached_the_device(emu, len(BAD_ACTIONS))


@pytest.mark.slow
def test_after_a_refusal_step_never_rearms_or_homes_only_reset_does(tmp_path):
    """Powered up 0.05 m off centre with ``initial="hanging"``: the explicit reset homes the
    cart (non-zero commands); after a refused command, three step() calls send nothing at all,
    no ARM and no command, where an automatic reset would have re-armed and homed again."""
    from ftsmc.envs.emulator import EmulatorOptions, EmulatorProcess

    with EmulatorProcess(tmp_path / "rig", EmulatorOptions(lockstep=True, x0_m=0.05)) as emu:
        with ftsmc.envs.make("hardware", **_hardware_options(emu, initial="hanging")) as env:
            env.reset()
            for _ in range(3):
                env.step(np.zeros(1))
            with pytest.raises(UnsafeCommandError):
                env.step(np.array([15 + 15j]))
            for _ in range(3):
                with pytest.raises(PlantStoppedError, match="call reset"):
                    env.step(np.array([1.0]))
            assert env.state.value == "configured"
        frames = _host_frames(emu)
    arms = [i for i, (t, _) in enumerate(frames) if t == "ARM"]
    assert len(arms) == 1
    commands = [c for t, c in frames[arms[0]:] if t == "FORCE_COMMAND"]
    assert any(c != 0 for c in commands)  # the reset did drive the cart home
    disarm = frames.index(("DISARM", None), arms[0])
    # After the refusal: zero, DISARM, and nothing but the close's own frames (no ARM, no drive).
    assert frames[disarm - 1] == ("FORCE_COMMAND", 0)
    assert all(t not in ("ARM", "FORCE_COMMAND") or c == 0 for t, c in frames[disarm:])
    assert not any(t == "ARM" for t, _ in frames[disarm:])


# -- the batch engine -----------------------------------------------------------------------


def test_batch_engine_checks_the_raw_commands_too():
    from ftsmc.envs.batch_mujoco import BatchMujocoCartPendulum

    batch = BatchMujocoCartPendulum([ftsmc.envs.make("mujoco") for _ in range(2)])
    with pytest.raises(PlantStoppedError, match="never reset"):
        batch.step(np.zeros(2))
    for bad in (np.array([15 + 15j, 0]), np.array(["5", "5"]), np.array([True, False]),
                np.ma.masked_array([5.0, 5.0], mask=[True, False]), np.array([5, 5], dtype=object),
                np.zeros(3), [1.0], ["5", "5"], 15 + 15j, None):
        batch.reset()
        batch.step(np.zeros(2))
        steps = batch.steps.copy()
        with pytest.raises(UnsafeCommandError, match="never sent to the actuator"):
            batch.step(bad)
        with pytest.raises(PlantStoppedError, match="call reset"):
            batch.step(np.zeros(2))
        np.testing.assert_array_equal(batch.steps, steps)  # nothing was stepped
    batch.reset()
    np.testing.assert_array_equal(command_array([1, 2.5], 2), [1.0, 2.5])
    np.testing.assert_array_equal(command_array(np.float32(0.5), 2), [0.5, 0.5])


# -- docs/guard.md: its table is what the check says -------------------------------------------

GUARD_DOC = Path(__file__).resolve().parents[1] / "docs" / "guard.md"
TABLE_START, TABLE_END = "<!-- refusals: start -->", "<!-- refusals: end -->"


def refusal_table() -> str:
    """The markdown table of every bad action and the one line it is refused with."""
    rows = ["| action | refused with (`UnsafeCommandError`; every path, word for word) |",
            "|---|---|"]
    for name, value in BAD_ACTIONS:
        kind, message = expected_refusal(value)
        text = re.sub(r" at 0x[0-9a-f]+", " at 0x...", message).replace("|", "\\|")
        prefix = "`ActionShapeError`: " if kind is ActionShapeError else ""
        rows.append(f"| `{name}` | {prefix}`{text}` |")
    return "\n".join(rows)


def test_docs_guard_md_lists_every_refusal_as_the_check_words_it():
    """docs/guard.md's table is generated from BAD_ACTIONS (``FTSMC_WRITE_DOCS=1`` rewrites it)."""
    import os  # noqa: PLC0415

    text = GUARD_DOC.read_text()
    head, rest = text.split(TABLE_START + "\n")
    _, tail = rest.split(TABLE_END)
    fresh = f"{head}{TABLE_START}\n{refusal_table()}\n{TABLE_END}{tail}"
    if os.environ.get("FTSMC_WRITE_DOCS") == "1":
        GUARD_DOC.write_text(fresh)
    assert text == fresh

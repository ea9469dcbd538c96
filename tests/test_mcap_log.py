"""MCAP logging: fast CDR encoder, round trip through mcap_ros2, crash safety, recovery.

Rows come from a synthetic but physically plausible run: the reduced pendulum of Eq. (42)
with a damped hinge, on a cart held near the rail centre by a PD force plus a sinusoidal
excitation, integrated with a 1 ms step.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import os
import signal
import subprocess
import sys
import textwrap
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from conftest import default_sigint
from mcap.reader import make_reader
from mcap_ros2._dynamic import serialize_dynamic
from mcap_ros2.decoder import DecoderFactory

from ftsmc.bench.logging import benchmark_log_cost
from ftsmc.io import CartPoleGeometry, RunInfo, TeeSink, cdr, collect_versions, run_guard
from ftsmc.io.mcap_log import McapSink, format_info, info, recover
from ftsmc.io.topics import plan_topics
from ftsmc.io.urdf import cart_pole_urdf, pole_quaternion
from ftsmc.models import CartPoleParameters, ReducedPendulumModel

REPO = Path(__file__).resolve().parents[1]

FIELDS = (
    "t", "theta", "theta_dot", "x", "x_dot", "force_n", "u_raw", "ref", "ref_dot", "ref_ddot",
    "e1", "e2", "s", "sdot", "chi_hat", "phi_hat", "u_eq", "u_reach", "u_robust", "mode",
    "theta_ddot_model", "theta_ddot_engine", "lumped_disturbance", "extra_unknown",
)  # fmt: skip
MODEL_XML = "<mujoco model='cart_pendulum'><worldbody/></mujoco>\n"


def synthetic_rows(duration_s: float = 3.0, dt: float = 1e-3, theta0: float = 0.4) -> list:
    """Rows of FIELDS: a pole falling from ``theta0`` and swinging, damped, on a moving cart."""
    params = CartPoleParameters()
    model = ReducedPendulumModel(params)
    damping = 0.8  # [1/s] hinge damping of the "engine", not in the nominal model
    th, om, x, v = theta0, 0.0, 0.0, 0.0
    rows = []
    for k in range(int(round(duration_s / dt))):
        t = k * dt
        u_raw = -8.0 * x - 4.0 * v + 3.0 * math.sin(2 * math.pi * 0.7 * t)
        u = max(-20.0, min(20.0, u_raw))
        f, b = model.f_b(th, om, t)
        acc_model = f + b * u
        acc = acc_model - damping * om
        a_x = float(params.cart_acceleration(th, om, acc, u))
        e1, e2 = th, om
        rows.append([
            t, th, om, x, v, u, u_raw, 0.0, 0.0, 0.0, e1, e2, e2 + 2.0 * e1, acc + 2.0 * e2,
            1.0 + 0.1 * t, 0.5 + 0.05 * math.sin(t), 0.5 * u, 0.3 * u, 0.2 * u,
            0.0 if t < 1.0 else 1.0, acc_model, acc, acc - acc_model, 42.0,
        ])  # fmt: skip
        v += dt * a_x
        x += dt * v
        om += dt * acc
        th += dt * om
    return rows


def run_info(**kw) -> RunInfo:
    kw.setdefault("config", {"duration_s": 3.0, "plant": {"pole_length_m": 0.5}})
    kw.setdefault("gains", {"lambda": 2.0, "k": [1.5, 0.5]})
    kw.setdefault("seed", 7)
    kw.setdefault("model_xml", MODEL_XML)
    kw.setdefault("mode_names", {0: "swing_up", 1: "balance"})
    return RunInfo.from_environment("synthetic", **kw)


def write_run(path: Path, rows, events=(), **kw) -> McapSink:
    sink = McapSink(path, **kw)
    sink.start(FIELDS, run_info())
    pending = list(events)
    for r in rows:
        sink.log_row(r)
        while pending and pending[0][0] <= r[0]:
            sink.log_event(*pending.pop(0))
    sink.finish({"ise": 1.25, "settling_time_s": 2.0})
    return sink


@dataclass
class Decoded:
    ros_msg: object
    log_time_ns: int
    sequence: int


def decoded(path: Path, topics=None) -> dict[str, list[Decoded]]:
    """Every message of the file, decoded by mcap_ros2 (raises if one does not decode)."""
    out: dict[str, list] = {}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _s, channel, message, msg in reader.iter_decoded_messages(topics=topics):
            out.setdefault(channel.topic, []).append(
                Decoded(msg, message.log_time, message.sequence)
            )
    return out


# --------------------------------------------------------------------------- encoder
GENERIC = {name: serialize_dynamic(name, text)[name] for name, text in cdr.SCHEMAS.items()}


def _stamp(t_ns: int) -> dict:
    return {"sec": t_ns // 10**9, "nanosec": t_ns % 10**9}


@pytest.mark.parametrize(
    "names, velocity, effort",
    [(["slider", "hinge"], True, True), (["s"], True, False), (list(FIELDS[1:]), False, False),
     (["a", "bb", "ccc"], False, True)],
)
def test_joint_state_bytes_equal_generic_encoder(names, velocity, effort):
    rng = np.random.default_rng(len(names))
    layout = cdr.joint_state_layout(names, velocity=velocity, effort=effort)
    n = 7
    t_ns = rng.integers(0, 10**12, n)
    pos, vel, eff = (rng.normal(size=(n, len(names))) * 1e3 for _ in range(3))
    pos[0, 0] = math.nan
    block = layout.encode_many(
        n, sec=t_ns // 10**9, nanosec=t_ns % 10**9, position=pos,
        **({"velocity": vel} if velocity else {}), **({"effort": eff} if effort else {}),
    ).tobytes()
    for i in range(n):
        ref = GENERIC["sensor_msgs/msg/JointState"]({
            "header": {"stamp": _stamp(int(t_ns[i])), "frame_id": ""}, "name": names,
            "position": list(pos[i]), "velocity": list(vel[i]) if velocity else [],
            "effort": list(eff[i]) if effort else [],
        })
        one = layout.encode(
            sec=int(t_ns[i] // 10**9), nanosec=int(t_ns[i] % 10**9), position=pos[i],
            **({"velocity": vel[i]} if velocity else {}),
            **({"effort": eff[i]} if effort else {}),
        )
        assert one == ref
        assert block[i * layout.size : (i + 1) * layout.size] == ref


def test_tf_string_log_bytes_equal_generic_encoder():
    frames = [("world", "cart"), ("cart", "pole")]
    layout = cdr.tf_message_layout(frames)
    q = pole_quaternion(0.7)
    values = {"0.sec": 3, "0.nanosec": 5, "1.sec": 3, "1.nanosec": 5,
              "0.translation": (0.12, 0.0, 0.0), "0.rotation": (0.0, 0.0, 0.0, 1.0),
              "1.translation": (0.0, -0.05, 0.0), "1.rotation": q}
    ref = GENERIC["tf2_msgs/msg/TFMessage"]({"transforms": [
        {"header": {"stamp": _stamp(3 * 10**9 + 5), "frame_id": p}, "child_frame_id": c,
         "transform": {"translation": dict(zip("xyz", values[f"{i}.translation"], strict=True)),
                       "rotation": dict(zip("xyzw", values[f"{i}.rotation"], strict=True))}}
        for i, (p, c) in enumerate(frames)
    ]})
    assert layout.encode(**values) == ref
    assert cdr.encode_string("<robot/> é") == GENERIC["std_msgs/msg/String"]({"data": "<robot/> é"})
    assert cdr.encode_log(2_000_000_123, 30, "safety", "force clamped") == GENERIC[
        "rcl_interfaces/msg/Log"
    ]({"stamp": _stamp(2_000_000_123), "level": 30, "name": "safety", "msg": "force clamped",
       "file": "", "function": "", "line": 0})


def test_row_records_equal_generic_encoder(tmp_path):
    """The vectorised encoder's per-step messages equal mcap_ros2's encoding of each row."""
    rows = synthetic_rows(0.05)
    path = tmp_path / "run.mcap"
    write_run(path, rows)
    topics = {t.topic: t for t in plan_topics(FIELDS)}
    col = {f: i for i, f in enumerate(FIELDS)}
    with open(path, "rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages():
            if channel.topic not in topics:
                continue
            k = message.sequence
            row, tp = rows[k], topics[channel.topic]
            msg = {"header": {"stamp": _stamp(int(round(row[0] * 1e9))), "frame_id": ""},
                   "name": list(tp.names)}
            for arr, srcs in tp.arrays().items():
                msg[arr] = [row[col[s]] if isinstance(s, str) else s for s in srcs]
            assert message.data == GENERIC["sensor_msgs/msg/JointState"](msg)


# --------------------------------------------------------------------------- round trip
def test_round_trip_every_message_decodes(tmp_path):
    rows = synthetic_rows(3.0)
    events = [(0.5, "safety_clamp", "force limited to 20 N"), (1.0, "mode", "swing_up -> balance")]
    path = tmp_path / "run.mcap"
    write_run(path, rows, events)
    n = len(rows)
    msgs = decoded(path)
    counts = {k: len(v) for k, v in msgs.items()}
    assert counts == {"/robot_description": 1, "/joint_states": n, "/tf": n, "/controller": n,
                      "/controller/state": n, "/events": 2, "/metrics": 1}

    col = {f: i for i, f in enumerate(FIELDS)}
    ctrl = msgs["/controller"]
    assert list(ctrl[0].ros_msg.name) == list(FIELDS[1:])  # the unknown extra field too
    got = np.array([m.ros_msg.position for m in ctrl])
    np.testing.assert_array_equal(got, np.array(rows)[:, 1:])
    stamps = np.array([m.ros_msg.header.stamp.sec * 10**9 + m.ros_msg.header.stamp.nanosec
                       for m in ctrl])
    np.testing.assert_array_equal(stamps, np.rint(np.array(rows)[:, 0] * 1e9).astype(np.int64))
    assert [m.log_time_ns for m in ctrl] == list(stamps)
    # The same values, one named field each (what Foxglove plots as /controller/state.e1).
    state = msgs["/controller/state"]
    for k in (0, 1234, n - 1):
        assert {f: getattr(state[k].ros_msg, f) for f in FIELDS[1:]} == dict(
            zip(FIELDS[1:], rows[k][1:], strict=True))
    assert [m.log_time_ns for m in state] == list(stamps)

    js = msgs["/joint_states"][1234].ros_msg
    r = rows[1234]
    assert list(js.name) == ["slider", "hinge"]
    assert list(js.position) == [r[col["x"]], r[col["theta"]]]
    assert list(js.velocity) == [r[col["x_dot"]], r[col["theta_dot"]]]
    assert list(js.effort) == [r[col["force_n"]], 0.0]

    # Sign convention: the pole axis +z, rotated by the cart->pole transform, leans to -x for
    # theta > 0 (ftsmc.envs.interface), and the cart frame sits at x.
    for k in (0, 700, 2900):
        tf = msgs["/tf"][k].ros_msg.transforms
        assert (tf[0].header.frame_id, tf[0].child_frame_id) == ("world", "cart")
        assert (tf[1].header.frame_id, tf[1].child_frame_id) == ("cart", "pole")
        assert tf[0].transform.translation.x == rows[k][col["x"]]
        q = tf[1].transform.rotation
        tip = _rotate((q.x, q.y, q.z, q.w), (0.0, 0.0, 1.0))
        th = rows[k][col["theta"]]
        np.testing.assert_allclose(tip, (-math.sin(th), 0.0, math.cos(th)), atol=1e-12)

    ev = msgs["/events"]
    assert [(m.ros_msg.name, m.ros_msg.msg, m.ros_msg.level) for m in ev] == [
        ("safety_clamp", "force limited to 20 N", 30), ("mode", "swing_up -> balance", 20)]
    assert [m.log_time_ns for m in ev] == [500_000_000, 1_000_000_000]
    assert msgs["/robot_description"][0].ros_msg.data == cart_pole_urdf(CartPoleGeometry())
    assert json.loads(msgs["/metrics"][0].ros_msg.data) == {"ise": 1.25, "settling_time_s": 2.0}


def _rotate(q, v):
    x, y, z, w = q
    u = np.array([x, y, z])
    v = np.asarray(v, dtype=float)
    return v + 2.0 * np.cross(u, np.cross(u, v) + w * v)


def test_metadata_and_attachment_make_the_log_self_describing(tmp_path):
    path = tmp_path / "run.mcap"
    write_run(path, synthetic_rows(0.2))
    with open(path, "rb") as f:
        reader = make_reader(f)
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        attachments = {a.name: a for a in reader.iter_attachments()}
        summary = reader.get_summary()
    run = meta["run"]
    versions = collect_versions()
    assert run["scenario"] == "synthetic"
    assert run["seed"] == "7"
    assert run["rerun_command"] == "ftsmc run synthetic --seed 7"
    assert run["package_version"] == versions["package_version"]
    assert run["git_commit"] == versions["git_commit"]
    assert run["model_xml_sha256"] == hashlib.sha256(MODEL_XML.encode()).hexdigest()
    assert json.loads(run["fields"]) == list(FIELDS)
    assert json.loads(run["mode_names"]) == {"0": "swing_up", "1": "balance"}
    assert json.loads(meta["config"]["json"]) == {"duration_s": 3.0,
                                                 "plant": {"pole_length_m": 0.5}}
    assert json.loads(meta["gains"]["json"]) == {"k": [1.5, 0.5], "lambda": 2.0}
    assert meta["dependencies"] == versions["dependencies"]
    assert "rerun-sdk" in meta["dependencies"] and "numpy" in meta["dependencies"]
    assert meta["metrics"] == {"ise": "1.25", "settling_time_s": "2.0"}
    assert meta["run_end"]["status"] == "completed"
    assert meta["run_end"]["rows"] == "200"
    assert attachments["model.xml"].data == MODEL_XML.encode()
    assert attachments["model.xml"].media_type == "application/xml"
    # Summary: statistics agree with the messages, chunks span at most 0.1 s of sim time.
    assert summary.statistics.message_count == 4 * 200 + 2
    spans = [(c.message_end_time - c.message_start_time) * 1e-9 for c in summary.chunk_indexes]
    assert max(spans) <= 0.1


def test_compaction_keeps_every_record_in_few_bounded_chunks(tmp_path):
    """The 0.1 s chunks merged in order into as few chunks of at most CHUNK_BYTES as fit, the
    first (definitions and URDF) on its own; every record kept."""
    from ftsmc.io.mcap_log import CHUNK_BYTES

    rows = synthetic_rows(3.0)
    events = [(0.5, "safety_clamp", "x"), (2.0, "mode", "y")]
    plain, packed = tmp_path / "plain.mcap", tmp_path / "packed.mcap"
    write_run(plain, rows, events)
    write_run(packed, rows, events, compact=True)
    a, b = info(plain), info(packed)
    with open(plain, "rb") as f:
        before = [c.uncompressed_size for c in make_reader(f).get_summary().chunk_indexes]
    with open(packed, "rb") as f:
        after = [c.uncompressed_size for c in make_reader(f).get_summary().chunk_indexes]
    assert after[0] == before[0] and sum(after) == sum(before)
    assert max(after) <= CHUNK_BYTES < min(x + y for x, y in itertools.pairwise(after[1:]))
    assert b["complete"] and len(after) == b["chunk_count"] < a["chunk_count"] // 5
    assert b["chunks_verified"] == b["chunk_count"]
    assert b["channels"] == a["channels"] and b["attachments"] == a["attachments"]
    # The two files were written one after the other: only their creation second may differ.
    for meta in (a["metadata"], b["metadata"]):
        meta["run"].pop("created_utc")
    assert {k: v for k, v in b["metadata"].items() if k != "run_end"} == {
        k: v for k, v in a["metadata"].items() if k != "run_end"}
    da, db = decoded(plain), decoded(packed)
    for topic, msgs in da.items():
        assert [(m.log_time_ns, m.sequence) for m in db[topic]] == [
            (m.log_time_ns, m.sequence) for m in msgs], topic
    assert not list(tmp_path.glob(".*partial"))


def test_van_der_pol_run_has_no_cart_pole_topics(tmp_path):
    fields = ("t", "x1", "x2", "u", "ref", "ref_dot", "s", "chi_hat")
    path = tmp_path / "vdp.mcap"
    sink = McapSink(path)
    sink.start(fields, RunInfo("vdp", geometry=None))
    for k in range(300):
        t = k * 1e-3
        sink.log_row([t, math.sin(t), math.cos(t), 0.1, 0.0, 0.0, 0.2, 1.0])
    sink.finish({})
    msgs = decoded(path)
    assert set(msgs) == {"/controller", "/controller/state", "/metrics"}
    assert list(msgs["/controller"][5].ros_msg.name) == list(fields[1:])
    assert msgs["/controller/state"][5].ros_msg.chi_hat == 1.0
    assert len(msgs["/controller"]) == 300


def test_bad_rows_and_finish_idempotent(tmp_path):
    sink = McapSink(tmp_path / "a.mcap")
    sink.finish({})  # never started: nothing to do
    sink.start(FIELDS, run_info())
    with pytest.raises(ValueError, match=r"row has 3 values but 24 fields"):
        sink.log_row([0.0, 1.0, 2.0])
    sink.log_row(synthetic_rows(0.001)[0])
    sink.finish({"a": 1.0})
    sink.finish({"a": 2.0})
    assert info(tmp_path / "a.mcap")["metadata"]["metrics"] == {"a": "1.0"}
    with pytest.raises(ValueError, match=r"fields must start with 't'"):
        McapSink(tmp_path / "b.mcap").start(("theta", "t"), run_info())
    with pytest.raises(ValueError, match=r"chunk_period_s must satisfy 0 < chunk_period_s <= 1 s"):
        McapSink(tmp_path / "c.mcap", chunk_period_s=0.0)


def test_run_guard_finishes_on_exception(tmp_path):
    path = tmp_path / "boom.mcap"
    with pytest.raises(ZeroDivisionError):
        with run_guard(TeeSink(McapSink(path))) as sink:
            sink.start(FIELDS, run_info())
            for r in synthetic_rows(0.3):
                sink.log_row(r)
            1 / 0  # noqa: B018
    d = info(path)
    assert d["complete"]
    assert d["channels"]["/controller"]["messages"] == 300
    assert d["metadata"]["run_end"]["status"].startswith("aborted: ZeroDivisionError")
    events = [m.ros_msg for m in decoded(path, ["/events"])["/events"]]
    assert [(e.name, e.level) for e in events] == [("aborted", 40)]


# --------------------------------------------------------------------------- crash safety
CHILD = textwrap.dedent(
    """
    import math, signal, sys, time
    sys.path.insert(0, {tests!r})
    from test_mcap_log import FIELDS, run_info, synthetic_rows
    from ftsmc.io import run_guard
    from ftsmc.io.mcap_log import McapSink
    paced = {paced!r}
    rows = synthetic_rows(30.0)
    with run_guard(McapSink({path!r})) as sink:
        sink.start(FIELDS, run_info())
        t0 = time.monotonic()
        for k, r in enumerate(rows):
            if paced and k % 10 == 0:
                time.sleep(max(0.0, t0 + r[0] - time.monotonic()))
            sink.log_row(r)
            if k % 20 == 0:
                print(r[0], flush=True)
        sink.finish({{}})
    """
)


def _start_child(path: Path, paced: bool) -> subprocess.Popen:
    code = CHILD.format(tests=str(REPO / "tests"), path=str(path), paced=paced)
    return subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True,
                            cwd=REPO, env={**os.environ, "PYTHONUNBUFFERED": "1"},
                            preexec_fn=default_sigint)


def _run_until(proc: subprocess.Popen, t_min: float) -> float:
    """Read the child's progress until it reports t >= t_min; returns the last t read."""
    last = -1.0
    while last < t_min:
        line = proc.stdout.readline()
        assert line, f"child exited early with {proc.wait()}"
        last = float(line)
    return last


@pytest.mark.parametrize("paced", [True, False], ids=["real-time", "as-fast-as-possible"])
def test_sigkill_loses_at_most_one_chunk_and_recovers(tmp_path, paced):
    path = tmp_path / "killed.mcap"
    proc = _start_child(path, paced)
    try:
        t_reported = _run_until(proc, 2.5 if paced else 10.0)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
        # Everything the child printed before the kill was logged before the kill.
        for line in proc.stdout:
            t_reported = float(line)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == -signal.SIGKILL
    torn = info(path)
    assert not torn["complete"]
    out = tmp_path / "recovered.mcap"
    kept = recover(path, out).kept
    d = info(out)
    assert d["complete"]
    assert d["message_count"] == kept
    assert d["metadata"]["recovery"]["messages_kept"] == str(kept)
    assert d["metadata"]["run"]["scenario"] == "synthetic"
    assert "model.xml" in d["attachments"]
    msgs = decoded(out)  # every kept message decodes
    t_last = msgs["/controller"][-1].log_time_ns * 1e-9
    n = len(msgs["/controller"])
    assert len(msgs["/joint_states"]) == len(msgs["/tf"]) == n
    # Rows are contiguous from t = 0, and what is lost is at most the chunk in progress:
    # 0.1 s of simulation (the issue allows about 1 s).
    assert n == round(t_last / 1e-3) + 1
    print(f"last row reported {t_reported:.3f} s, last row recovered {t_last:.3f} s")
    assert t_reported - t_last <= 0.1 + 1e-3, (t_reported, t_last)


def test_sigterm_and_sigint_finish_the_file(tmp_path):
    for sig in (signal.SIGTERM, signal.SIGINT):
        path = tmp_path / f"{sig.name}.mcap"
        proc = _start_child(path, paced=True)
        try:
            _run_until(proc, 0.5)
            proc.send_signal(sig)
            rc = proc.wait(timeout=120)  # a loaded machine starts Python slowly
        finally:
            if proc.poll() is None:
                proc.kill()
        assert rc != 0
        d = info(path)
        assert d["complete"], sig
        status = d["metadata"]["run_end"]["status"]
        assert status.startswith("aborted: " + ("SIGTERM" if sig == signal.SIGTERM
                                                else "KeyboardInterrupt")), status


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_a_signal_during_a_chunk_write_waits_for_the_chunk(tmp_path, monkeypatch, sig):
    # A signal's exception lands wherever the main thread is. Delivered in the middle of a chunk
    # write (here: as the chunk is about to be made), it used to stop the write half
    # done, and those rows were lost or the file could not be finished (seen once in make test).
    # Now the chunk is written whole, then the exception is raised and the log is finished.
    write, sent = McapSink._write_rows, []

    def signalled_write(self, *args, **kwargs):
        if not sent and self.rows_logged >= 200:  # a chunk in the middle of the run
            sent.append(sig)
            os.kill(os.getpid(), sig)  # handled at the next bytecode: inside this chunk
        return write(self, *args, **kwargs)

    monkeypatch.setattr(McapSink, "_write_rows", signalled_write)
    # Ctrl-C as a foreground process sees it: an xdist worker, like a shell's background job,
    # runs with SIGINT ignored.
    previous_sigint = signal.signal(signal.SIGINT, signal.default_int_handler)
    path = tmp_path / "signalled.mcap"
    rows = synthetic_rows(1.0)
    expected = SystemExit if sig == signal.SIGTERM else KeyboardInterrupt
    logged = 0
    try:
        with pytest.raises(expected):
            with run_guard(McapSink(path)) as sink:
                sink.start(FIELDS, run_info())
                for row in rows:
                    logged += 1  # counted first: the row whose log_row is signalled is logged
                    sink.log_row(row)
    finally:
        signal.signal(signal.SIGINT, previous_sigint)
    assert sent == [sig] and 200 <= logged < len(rows)
    d = info(path)
    assert d["complete"]
    assert d["metadata"]["run_end"]["status"].startswith(
        "aborted: " + ("SIGTERM" if sig == signal.SIGTERM else "KeyboardInterrupt"))
    assert int(d["metadata"]["run_end"]["rows"]) == logged  # every row logged is in the file
    assert len(decoded(path)["/controller"]) == logged


def test_recover_a_file_cut_in_the_middle_of_a_chunk(tmp_path):
    path = tmp_path / "run.mcap"
    write_run(path, synthetic_rows(2.0), compact=False)  # the 0.1 s chunks a kill leaves
    data = path.read_bytes()
    with open(path, "rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    cut = chunks[2].chunk_start_offset + chunks[2].chunk_length // 2
    torn = tmp_path / "torn.mcap"
    torn.write_bytes(data[:cut])
    assert "torn record" in info(torn)["stopped_at"]
    kept = recover(torn, tmp_path / "fixed.mcap").kept
    msgs = decoded(tmp_path / "fixed.mcap")
    # Chunk 0 holds the URDF; chunks 1 holds the first rows (3 messages per row).
    rows_kept = len(msgs["/controller"])
    assert kept == 1 + 4 * rows_kept  # joint states, controller, controller state, tf
    assert rows_kept > 0 and rows_kept == len(msgs["/tf"])


def test_info_and_format_info(tmp_path):
    path = tmp_path / "run.mcap"
    write_run(path, synthetic_rows(1.0), [(0.2, "mode", "x")])
    d = info(path)
    assert d["complete"] and d["profile"] == "ros2"
    assert d["channels"]["/tf"] == {"schema": "tf2_msgs/msg/TFMessage", "messages": 1000}
    assert d["duration_s"] == pytest.approx(0.999)
    text = format_info(path)
    for needle in ("status:    complete", "/joint_states", "sensor_msgs/msg/JointState",
                   "rerun_command: ftsmc run synthetic --seed 7", "model.xml"):
        assert needle in text


def test_benchmark_reports_costs(tmp_path):
    r = benchmark_log_cost(n=2000, path=tmp_path / "b.mcap", repeats=1, substeps=2)
    assert set(r) >= {"us_per_log_row", "loop_us_per_step", "loop_us_per_step_logged",
                      "slowdown", "us_per_row_generic_ros2", "bytes_per_row",
                      "us_per_row_in_blocks"}
    assert all(math.isfinite(v) for v in r.values())
    assert info(tmp_path / "b.mcap")["channels"]["/controller"]["messages"] == 2000


def test_time_based_chunks_bound_what_a_kill_loses(tmp_path):
    """A chunk is on disk as soon as its period of sim time has been logged."""
    for period in (0.1, 0.5):
        path = tmp_path / f"sync{period}.mcap"
        sink = McapSink(path, chunk_period_s=period, compact=False)
        sink.start(FIELDS, run_info())
        for r in synthetic_rows(2.0)[:1501]:
            sink.log_row(r)
        # Not finished: what is on disk now is what a SIGKILL would leave.
        d = info(path)
        assert not d["complete"]
        assert 1.5 - period - 1e-9 <= d["end_s"] <= 1.5
        sink.finish({})
        with open(path, "rb") as f:
            chunks = make_reader(f).get_summary().chunk_indexes
        spans = [(c.message_end_time - c.message_start_time) * 1e-9 for c in chunks]
        assert max(spans) <= period


# --------------------------------------------------------------------------- ROS 2 tools
@pytest.mark.parametrize("compact", [False, True])
@pytest.mark.parametrize("store_name", ["ROS2_HUMBLE", "ROS2_JAZZY"])
def test_rosbags_decodes_every_message_and_reads_the_qos(tmp_path, store_name, compact):
    """rosbags (an independent reader) decodes every message with its own typestore (types it
    lacks registered from the log's schemas) and parses each channel's offered QoS, in the
    0.1 s chunks of a run and in the few compacted chunks ``ftsmc run`` leaves."""
    from rosbags.interfaces import QosDurability, QosReliability
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    rows = synthetic_rows(1.0)
    path = tmp_path / "run.mcap"
    write_run(path, rows, [(0.5, "mode", "swing_up -> balance")], compact=compact)
    assert (info(path)["chunk_count"] <= 3) == compact  # 11 of 0.1 s, or 3 of <= 1 MiB
    store = get_typestore(getattr(Stores, store_name))
    counts: dict[str, int] = {}
    with Reader(path) as reader:
        for c in reader.connections:
            qos = c.ext.offered_qos_profiles
            assert len(qos) == 1 and qos[0].reliability == QosReliability.RELIABLE, c.topic
            latched = c.topic == "/robot_description"
            assert qos[0].durability == (QosDurability.TRANSIENT_LOCAL if latched
                                         else QosDurability.VOLATILE), c.topic
            if c.msgtype not in store.types:
                store.register(get_types_from_msg(c.msgdef.data, c.msgtype))
        last = {}
        for c, _t, raw in reader.messages():
            last[c.topic] = store.deserialize_cdr(raw, c.msgtype)
            counts[c.topic] = counts.get(c.topic, 0) + 1
    n = len(rows)
    assert counts == {"/robot_description": 1, "/joint_states": n, "/tf": n, "/controller": n,
                      "/controller/state": n, "/events": 1, "/metrics": 1}
    state = last["/controller/state"]
    assert state.__msgtype__ == "ftsmc_msgs/msg/ControllerState"
    assert [getattr(state, f) for f in FIELDS[1:]] == rows[-1][1:]


def test_wall_clock_time_base_and_log_rate(tmp_path):
    import time

    path = tmp_path / "wall.mcap"
    before = time.time_ns()
    sink = McapSink(path, time_base="wall", log_rate_hz=50.0)
    sink.start(FIELDS, run_info())
    rows = synthetic_rows(1.0)
    for r in rows:
        sink.log_row(r)
    sink.log_event(0.5, "mode", "x")
    sink.finish({})
    run = info(path)["metadata"]["run"]
    start = int(run["start_time_ns"])
    assert before - 1000 <= start <= time.time_ns() and run["time_base_kind"] == "wall"
    msgs = decoded(path, ["/controller", "/events"])
    ctrl = msgs["/controller"]
    # Rows at the 50 Hz grid: t = 0, 0.02, ... 0.98 s (the first row of each period).
    assert [round((m.log_time_ns - start) * 1e-9, 9) for m in ctrl] == [
        round(k * 0.02, 9) for k in range(50)]
    stamp = ctrl[7].ros_msg.header.stamp
    assert stamp.sec * 10**9 + stamp.nanosec == ctrl[7].log_time_ns
    assert [m.log_time_ns - start for m in msgs["/events"]] == [500_000_000]
    from ftsmc.io.rerun_view import read_controller

    fields, data = read_controller(path)  # back on the run's own time axis
    np.testing.assert_allclose(data[:, 0], np.arange(50) * 0.02, atol=1e-9)
    np.testing.assert_array_equal(data[:, 1:], np.array(rows)[::20, 1:])


# --------------------------------------------------------------------------- blocks of rows
def _messages(path: Path) -> list[tuple[str, int, int, bytes]]:
    """(topic, log time, sequence, payload) of every message in file order of time."""
    with open(path, "rb") as f:
        return [(c.topic, m.log_time, m.sequence, m.data)
                for _s, c, m in make_reader(f).iter_messages(log_time_order=True)]


@pytest.mark.parametrize("block", [1, 37, 100, 2000])
def test_blocks_of_rows_log_the_messages_of_rows_one_by_one(tmp_path, block):
    """``log_rows`` in blocks of any size (2000 rows: more than one chunk holds) writes the
    messages ``log_row`` writes, byte for byte, events spliced at their times, and no chunk
    over CHUNK_BYTES."""
    from ftsmc.io.mcap_log import CHUNK_BYTES

    rows = synthetic_rows(3.0)
    events = [(0.0, "mode", "start"), (0.5004, "safety", "clamp began"),
              (1.2, "mode", "swing_up -> balance"), (2.9995, "stop", "end")]
    write_run(tmp_path / "rows.mcap", rows, events, compact=False)
    sink = McapSink(tmp_path / "blocks.mcap", compact=False)
    sink.start(FIELDS, run_info())
    pending = list(events)
    for start in range(0, len(rows), block):
        part = rows[start:start + block]
        sink.log_rows(np.array(part))
        while pending and pending[0][0] <= part[-1][0]:
            sink.log_event(*pending.pop(0))
    assert sink.last_t_s == rows[-1][0]
    sink.finish({"ise": 1.25, "settling_time_s": 2.0})
    assert sink.rows_logged == len(rows)
    assert _messages(tmp_path / "blocks.mcap") == _messages(tmp_path / "rows.mcap")
    with open(tmp_path / "blocks.mcap", "rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    assert max(c.uncompressed_size for c in chunks) <= CHUNK_BYTES + 4096  # + a few events


def test_blocks_keep_the_order_of_rows_logged_before_them_and_their_rate(tmp_path):
    """Rows of ``log_row`` queued before a block stay before it; with ``log_rate_hz`` a
    block keeps the rows the rate keeps one by one; a block of the wrong shape is refused
    with its shape."""
    rows = synthetic_rows(1.0)
    write_run(tmp_path / "rows.mcap", rows, log_rate_hz=50.0)
    sink = McapSink(tmp_path / "mixed.mcap", log_rate_hz=50.0)
    sink.start(FIELDS, run_info())
    for r in rows[:5]:
        sink.log_row(r)
    sink.log_rows(np.array(rows[5:500]))
    for r in rows[500:503]:
        sink.log_row(r)
    sink.log_rows(np.array(rows[503:]))
    with pytest.raises(ValueError, match=r"rows has shape \(2, 3\) but 24 fields"):
        sink.log_rows(np.zeros((2, 3)))
    sink.finish({"ise": 1.25, "settling_time_s": 2.0})
    assert _messages(tmp_path / "mixed.mcap") == _messages(tmp_path / "rows.mcap")
    assert sink.rows_logged == 50


def test_tee_takes_blocks_only_if_every_sink_does(tmp_path):
    """A tee of block sinks takes blocks at the shortest period; one sink that takes rows
    one by one (a live viewer stamps each as it comes) makes the tee take rows."""

    class RowsOnly:
        def log_row(self, row):
            pass

    a = McapSink(tmp_path / "a.mcap", chunk_period_s=0.1)
    b = McapSink(tmp_path / "b.mcap", chunk_period_s=0.05)
    # blocks of 1 s of simulation time, at most a chunk period of wall time late
    assert (a.block_period_s, a.block_wall_s) == (1.0, 0.1)
    assert (TeeSink(a, b).block_period_s, TeeSink(a, b).block_wall_s) == (1.0, 0.05)
    assert TeeSink(a, RowsOnly()).block_period_s is None
    assert TeeSink(a, RowsOnly()).block_wall_s is None
    assert TeeSink().block_period_s is None


def test_a_runs_log_in_blocks_keeps_chunks_of_one_period(tmp_path):
    """Through the closed-loop runner (blocks of 1 s) every chunk of rows spans at most
    ``chunk_period_s``, one chunk a cell of the period's grid, and the log holds every row of
    the run."""
    from ftsmc.experiment import runner, scenarios
    from ftsmc.experiment.run_record import run_info as record_info

    built = scenarios.build(scenarios.load_scenario("swingup"), duration_s=2.0)
    sink = McapSink(tmp_path / "run.mcap")
    result = runner.run_closed_loop(built.env, built.controller, built.reference,
                                    state_keys=built.state_keys, duration_s=2.0, sinks=[sink],
                                    nominal_model=built.nominal_model,
                                    run_info=record_info(built, built.config))
    with open(tmp_path / "run.mcap", "rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    spans = [(c.message_end_time - c.message_start_time) * 1e-9 for c in chunks]
    assert max(spans) <= 0.1
    assert sum(span > 0.09 for span in spans) == 20  # 2 s of rows in 0.1 s chunks
    joint = [m for m in _messages(tmp_path / "run.mcap") if m[0] == "/joint_states"]
    assert [m[1] for m in joint] == [int(round(t * 1e9)) for t in result["t"]]

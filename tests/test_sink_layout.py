"""A log's layout built once a field list (ftsmc/io/sink_layout.py): shared where read-only,
per sink where written, the same messages as before whatever runs beside it."""

from __future__ import annotations

import threading

import numpy as np
import pytest
from mcap.reader import make_reader
from test_mcap_log import FIELDS, run_info, synthetic_rows

from ftsmc.io import CartPoleGeometry
from ftsmc.io.mcap_log import McapSink
from ftsmc.io.sink_layout import sink_layout


def _messages(path) -> list[tuple[str, int, int, bytes]]:
    with open(path, "rb") as f:
        return [(channel.topic, message.sequence, message.log_time, bytes(message.data))
                for _, channel, message in make_reader(f).iter_messages()]


def _write_blocks(path, blocks, barrier=None) -> McapSink:
    sink = McapSink(path)
    sink.start(FIELDS, run_info())
    for block in blocks:
        if barrier is not None:
            barrier.wait()  # the two sinks' blocks in step, their builders busy at once
        sink.log_rows(block)
    sink.finish({"ise": 1.0})
    return sink


def test_the_layout_is_built_once_and_each_sink_has_its_own_buffers(tmp_path):
    args = (FIELDS, True, CartPoleGeometry().pivot_offset_m, True, "lz4", True, True)
    layout = sink_layout(*args)
    assert sink_layout(*args) is layout
    assert sink_layout(FIELDS, True, (0.0, 0.0, 0.1), True, "lz4", True, True) is not layout
    a, b = McapSink(tmp_path / "a.mcap"), McapSink(tmp_path / "b.mcap")
    a.start(FIELDS, run_info())
    b.start(FIELDS, run_info())
    encoders = [layout.sink_encoder(), layout.sink_encoder()]
    rows = np.asarray(synthetic_rows(0.01), dtype=float)
    first = encoders[0].encode(rows, 0)[0].tobytes()
    encoders[1].encode(rows[::-1].copy(), 5)  # the other encoder's buffer, not this one's
    assert encoders[0].encode(rows, 0)[0].tobytes() == first
    builders = [layout.sink_builder(), layout.sink_builder()]
    if isinstance(layout.builder, str):
        pytest.skip(f"no C chunk builder here: {layout.builder}")
    assert builders[0] is not builders[1] is not layout.builder
    a.finish({})
    b.finish({})
    assert _messages(tmp_path / "a.mcap") == _messages(tmp_path / "b.mcap")


def test_two_sinks_writing_at_once_write_what_one_writes_alone(tmp_path):
    """Two logs of the same fields written from two threads, block for block in step: each
    holds exactly the messages of the same log written alone."""
    rows = np.asarray(synthetic_rows(3.0), dtype=float)
    blocks = [rows[k:k + 1000] for k in range(0, len(rows), 1000)]
    alone = _messages(_write_blocks(tmp_path / "alone.mcap", blocks).path)
    other = [b.copy() for b in blocks]
    for b in other:
        b[:, 1:] *= -1.5  # different values, the same times
    barrier = threading.Barrier(2)
    threads = [threading.Thread(target=_write_blocks, args=(tmp_path / f"{name}.mcap", bl,
                                                            barrier))
               for name, bl in (("one", blocks), ("two", other))]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(alone) == 3000 * 4 + 2  # joint states, tf, controller, state; URDF, metrics
    assert _messages(tmp_path / "one.mcap") == alone
    two = _messages(tmp_path / "two.mcap")
    assert [m[:3] for m in two] == [m[:3] for m in alone] and two != alone


def test_a_bad_field_list_is_refused_every_time(tmp_path):
    for _ in range(2):  # an error is never kept as a layout
        with pytest.raises(ValueError, match="fields must start with 't'"):
            McapSink(tmp_path / "bad.mcap").start(("theta", "t"), run_info())
    assert not (tmp_path / "bad.mcap").exists()


def test_the_urdf_is_kept_per_geometry_and_built_for_one_that_cannot_be_a_key():
    from ftsmc.io.sink_layout import urdf_of
    from ftsmc.io.urdf import cart_pole_urdf

    geometry = CartPoleGeometry(pole_length_m=0.61)
    assert urdf_of(geometry) is urdf_of(CartPoleGeometry(pole_length_m=0.61))
    assert urdf_of(geometry) == cart_pole_urdf(geometry) != cart_pole_urdf(CartPoleGeometry())
    listed = CartPoleGeometry(pivot_offset_m=[0.0, -0.05, 0.0])  # unhashable
    assert urdf_of(listed) == cart_pole_urdf(listed)


def test_the_urdf_robot_name_is_written_as_given_and_a_name_needing_escapes_is_refused():
    import xml.etree.ElementTree as ElementTree

    from ftsmc.errors import ConfigError
    from ftsmc.io.urdf import cart_pole_urdf

    assert ElementTree.fromstring(cart_pole_urdf(name="rig-2.a_b")).get("name") == "rig-2.a_b"
    for bad in ('a"b', "a<b", "a b", "", 3):
        with pytest.raises(ConfigError, match=r"name must satisfy a robot name of letters, "
                                              r"digits, '_', '-' and '.', got"):
            cart_pole_urdf(name=bad)

"""The bulk topic reader behind ``ftsmc view`` gives exactly what the ``mcap`` package's reader
gives: the same log times and payloads in the same order, on a real run's log, on a recovered
log, and on files of the ``mcap`` package's own writer (zstd, lz4, none; with or without message
indexes; log times out of order across chunks); a file without a chunk index is left to the
``mcap`` reader (None)."""

from __future__ import annotations

import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType, IndexType, Writer

from ftsmc.cli.main import main
from ftsmc.io.mcap_columns import topic_messages
from ftsmc.io.rerun_view import read_controller


def _reference(path, topic):
    with open(path, "rb") as f:
        return [(m.log_time, m.data) for _s, _c, m in make_reader(f).iter_messages(topics=[topic])]


def _same(path, topic):
    times, payloads = topic_messages(path, topic)
    assert list(zip(times.tolist(), payloads, strict=True)) == _reference(path, topic)
    return len(payloads)


@pytest.fixture(scope="module")
def run_log(tmp_path_factory):
    out = tmp_path_factory.mktemp("run") / "run"
    assert main(["run", "pendulum", "--duration", "1.5", "--no-progress", "--out",
                 str(out)]) == 0
    return out / "run.mcap"


def test_a_runs_log_reads_as_the_mcap_reader_reads_it(run_log, tmp_path):
    assert _same(run_log, "/controller") == 1500
    with open(run_log, "rb") as f:
        topics = {c.topic for c in make_reader(f).get_summary().channels.values()}
    assert len(topics) >= 5
    for topic in topics:  # every topic, the rarely written ones included
        _same(run_log, topic)
    fixed = tmp_path / "fixed.mcap"
    assert main(["log", "recover", str(run_log), str(fixed)]) == 0
    assert _same(fixed, "/controller") == 1500
    fields, rows = read_controller(fixed)
    assert fields[0] == "t" and rows.shape == (1500, len(fields))


@pytest.mark.parametrize("compression", [CompressionType.ZSTD, CompressionType.LZ4,
                                         CompressionType.NONE])
@pytest.mark.parametrize("indexes", [IndexType.ALL, IndexType.CHUNK])
def test_another_writers_chunks_read_in_log_time_order(tmp_path, compression, indexes):
    path = tmp_path / "other.mcap"
    with open(path, "wb") as f:
        w = Writer(f, chunk_size=512, compression=compression, index_types=indexes)
        w.start()
        schema = w.register_schema("s", "jsonschema", b"{}")
        a = w.register_channel("/a", "json", schema)
        b = w.register_channel("/b", "json", schema)
        # /a's times fall back at message 100 (a second chunk sequence), equal times keep order
        for i in range(200):
            t = (i if i < 100 else i - 150) * 1000 + 10**9
            w.add_message(a, log_time=t, data=b'{"i": %d}' % i, publish_time=t)
            w.add_message(b, log_time=t, data=b'{"b": %d}' % i, publish_time=t)
            if i % 7 == 0:
                w.add_message(a, log_time=t, data=b'{"dup": %d}' % i, publish_time=t)
        w.finish()
    assert _same(path, "/a") == 229
    assert _same(path, "/b") == 200
    assert topic_messages(path, "/none")[1] == []


def test_a_file_without_chunk_index_is_left_to_the_mcap_reader(tmp_path):
    path = tmp_path / "flat.mcap"
    with open(path, "wb") as f:
        w = Writer(f, use_chunking=False)
        w.start()
        c = w.register_channel("/a", "json", w.register_schema("s", "jsonschema", b"{}"))
        w.add_message(c, log_time=1, data=b"{}", publish_time=1)
        w.finish()
    assert topic_messages(path, "/a") is None


def test_several_topics_in_one_pass_read_as_the_mcap_reader_reads_each(run_log):
    from ftsmc.io.mcap_columns import topics_messages

    with open(run_log, "rb") as f:
        topics = sorted({c.topic for c in make_reader(f).get_summary().channels.values()})
    found = topics_messages(run_log, [*topics, "/no_such_topic"])
    for topic in topics:
        times, payloads = found[topic]
        assert list(zip(times.tolist(), payloads, strict=True)) == _reference(run_log, topic)
    assert len(found["/no_such_topic"][1]) == 0

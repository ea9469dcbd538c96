"""What a log's first bytes say, kept when they are damaged: the channel definitions come from
more than one place, a flipped magic byte or header opcode costs those bytes only, recover
never invents a message, and a recovered file carries the data-section CRC that tells later
damage. Every check compares with the intact log message by message (the ``mcap`` package's
reader, CRCs validated)."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_log_damage import _chunks, _content  # noqa: E402
from test_mcap_log import synthetic_rows, write_run  # noqa: E402

from ftsmc.io.mcap_info import info  # noqa: E402
from ftsmc.io.mcap_log import DEFINITIONS_EVERY_CHUNKS  # noqa: E402
from ftsmc.io.mcap_recover import recover  # noqa: E402
from ftsmc.io.mcap_scan import scan  # noqa: E402


def _killed(tmp_path: Path, duration_s: float) -> tuple[Path, list]:
    """The log of a run killed after ``duration_s``: its chunks (0.1 s each, uncompacted) and
    nothing after them (no summary, no footer)."""
    whole = tmp_path / "whole.mcap"
    write_run(whole, synthetic_rows(duration_s), compact=False)
    chunks = _chunks(whole)
    killed = tmp_path / "killed.mcap"
    killed.write_bytes(whole.read_bytes()[: chunks[-1][1]])
    return killed, chunks


def _flip(path: Path, offset: int, bit: int = 3) -> Path:
    data = bytearray(path.read_bytes())
    data[offset] ^= 1 << bit
    out = path.with_name(f"flipped-{offset}.mcap")
    out.write_bytes(bytes(data))
    return out


def test_a_flipped_bit_in_a_killed_logs_first_chunk_costs_that_chunk_only(tmp_path):
    killed, chunks = _killed(tmp_path, 3.0)
    assert len(chunks) > DEFINITIONS_EVERY_CHUNKS  # copies of the definitions after chunk 0
    start, end, first = chunks[0]
    damaged = _flip(killed, (start + end) // 2)
    fixed = tmp_path / "fixed.mcap"
    r = recover(damaged, fixed)
    # The killed file holds every chunk of the whole one: the same messages.
    original = _content((tmp_path / "whole.mcap").read_bytes())["messages"]
    got = _content(fixed.read_bytes())["messages"]
    assert not got - original  # nothing altered or invented
    assert sum(original.values()) - sum(got.values()) == sum(first.values())
    assert r.orphaned == 0 and r.kept == sum(original.values()) - sum(first.values())


def test_what_no_definition_survived_for_is_said_not_hidden(tmp_path):
    # Shorter than one repetition: the first chunk is the only copy of the definitions.
    killed, chunks = _killed(tmp_path, 0.5)
    assert len(chunks) < DEFINITIONS_EVERY_CHUNKS
    start, end, first = chunks[0]
    r = recover(_flip(killed, (start + end) // 2), tmp_path / "fixed.mcap")
    intact_after = sum(sum(c.values()) for _, _, c in chunks[1:])
    assert r.kept == 0 and r.orphaned == intact_after
    lines = r.lines()
    assert f"dropped {intact_after} intact messages: no copy of their channel's definition " \
        "survived" in lines
    assert "dropped nothing" not in lines


@pytest.mark.parametrize("bit", range(8))
def test_a_flipped_magic_bit_costs_the_magic_bytes_only(tmp_path, bit):
    whole = tmp_path / "whole.mcap"
    write_run(whole, synthetic_rows(1.0))
    damaged = _flip(whole, 3, bit)
    d = info(damaged)  # read, not refused
    assert d["status"] == "damaged" and "opening magic bytes are damaged" in d["stopped_at"]
    fixed = tmp_path / "fixed.mcap"
    recover(damaged, fixed)
    assert _content(fixed.read_bytes())["messages"] == _content(whole.read_bytes())["messages"]
    assert info(fixed)["complete"]


def test_a_flipped_header_opcode_is_damage_not_a_message(tmp_path):
    """The header's opcode 0x01 read as 0x05 (a message) once gave a /controller message at
    t = 8.4e9 s: a message before any channel is defined is damage."""
    whole = tmp_path / "whole.mcap"
    write_run(whole, synthetic_rows(1.0))
    data = bytearray(whole.read_bytes())
    assert data[8] == 0x01
    data[8] = 0x05
    damaged = tmp_path / "opcode.mcap"
    damaged.write_bytes(bytes(data))
    s = scan(damaged)
    assert s.damage and s.damage[0].offset == 8
    fixed = tmp_path / "fixed.mcap"
    recover(damaged, fixed)
    assert _content(fixed.read_bytes())["messages"] == _content(whole.read_bytes())["messages"]


def test_a_recovered_file_carries_its_data_crc_so_later_damage_shows(tmp_path):
    killed, _ = _killed(tmp_path, 1.0)
    fixed = tmp_path / "fixed.mcap"
    recover(killed, fixed)
    assert info(fixed)["complete"]
    data = fixed.read_bytes()
    at = data.index(b"recovery")  # the recovery metadata record: no CRC of its own
    damaged = tmp_path / "later.mcap"
    damaged.write_bytes(data[:at] + b"R" + data[at + 1:])
    d = info(damaged)
    assert not d["complete"] and "the data section does not match its CRC" in d["stopped_at"]


def test_the_crc_fast_path_vouches_only_for_a_whole_intact_file(tmp_path):
    from ftsmc.io.mcap_scan import intact_by_crcs

    whole = tmp_path / "whole.mcap"
    write_run(whole, synthetic_rows(1.0))
    assert intact_by_crcs(whole) and info(whole)["complete"]
    data = whole.read_bytes()
    for offset in (0, 9, len(data) // 3, len(data) // 2, len(data) - 40, len(data) - 1):
        assert not intact_by_crcs(_flip(whole, offset)), offset
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[:-1])
    assert not intact_by_crcs(cut) and not intact_by_crcs(tmp_path / "missing.mcap")

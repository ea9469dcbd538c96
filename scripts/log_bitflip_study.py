"""What one flipped bit costs a finished run log: ``ftsmc log recover`` against the intact chunks.

For each duration this records the log as a user does (``ftsmc run SCENARIO --duration D``),
then, ``--flips`` times, flips one bit at a random offset of a copy of it (a fresh copy each
time, so each case is one damaged bit), runs ``ftsmc log info`` and ``ftsmc log recover`` on it
(the command line's ``main``, in this process) and compares what was recovered, message by
message (topic, log time, sequence, payload), with what it should be: every message of every
chunk the bit missed (a bit outside every chunk, in an index, metadata, an attachment or the
summary, should cost no message, and so should a bit of a chunk's compressed stream that still
decompresses to the same records, its CRC matching). It writes a markdown table: per log, its
chunks and messages, how many bits hit a chunk (and how many of those left it intact), the
fewest and mean share of messages kept, in how many cases the recovered messages were exactly
those of the intact chunks, and how many times ``log info`` exited 1 (``INCOMPLETE`` or
``DAMAGED``).

Example (the figures in ``docs/logging.md``)::

    .venv/bin/python scripts/log_bitflip_study.py --durations 20 120 --flips 50 --seed 0 \\
        --out /tmp/bitflip.md
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import hashlib
import io
import random
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

from mcap.exceptions import EndOfFile
from mcap.reader import make_reader
from mcap.records import Message
from mcap.stream_reader import StreamReader

from ftsmc.cli.main import main as ftsmc_main

Key = tuple[int, int, int, bytes]  # channel id, log time, sequence, payload digest


def _key(m: Message) -> Key:
    return (m.channel_id, m.log_time, m.sequence, hashlib.blake2b(m.data, digest_size=8).digest())


def record_log(scenario: str, duration_s: float, out: Path) -> Path:
    """``ftsmc run SCENARIO --duration D --out OUT``, as a user runs it; the log's path."""
    # task=none: the log is what is studied, so a short run need not swing up to count.
    subprocess.run([sys.executable, "-m", "ftsmc.cli", "run", scenario, "--duration",
                    str(duration_s), "--set", "task=none", "--no-progress", "--overwrite",
                    "--out", str(out)],
                   check=True, stdout=subprocess.DEVNULL)
    return out / "run.mcap"


def _records(raw: bytes):
    """The records of ``raw`` (a chunk and its message indexes), the chunk's opened up."""
    records = StreamReader(io.BytesIO(raw), skip_magic=True, validate_crcs=True).records
    with contextlib.suppress(EndOfFile):
        yield from records


def _chunk_messages(raw: bytes) -> collections.Counter | None:
    """The messages of one chunk record, its CRC checked; None if it does not read."""
    try:
        return collections.Counter(_key(r) for r in _records(raw) if isinstance(r, Message))
    except Exception:  # any way a damaged chunk fails to read: it is not intact
        return None


def chunk_messages(path: Path) -> list[tuple[int, int, collections.Counter]]:
    """``(start offset, end offset, messages)`` of every chunk of an intact finished log."""
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
        chunks = []
        for ci in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
            f.seek(ci.chunk_start_offset)
            raw = f.read(ci.chunk_length)
            keys = _chunk_messages(raw)
            chunks.append((ci.chunk_start_offset, ci.chunk_start_offset + ci.chunk_length, keys))
    return chunks


def recovered_messages(path: Path) -> collections.Counter:
    """Every message of a recovered log, by channel topic (ids may be renumbered)."""
    with open(path, "rb") as f:
        out = collections.Counter()
        for _schema, channel, m in make_reader(f).iter_messages():
            out[(channel.topic, *_key(m)[1:])] += 1
    return out


def _run_cli(argv: list[str]) -> int:
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        return ftsmc_main(argv)


def study(log: Path, flips: int, rng: random.Random, work: Path) -> dict:
    """Flip one bit ``flips`` times (each in a fresh copy of ``log``) and recover each copy."""
    chunks = chunk_messages(log)
    with open(log, "rb") as f:
        topics = {c.id: c.topic for c in make_reader(f).get_summary().channels.values()}

    def by_topic(keys: collections.Counter) -> collections.Counter:
        return collections.Counter({(topics[k[0]], *k[1:]): n for k, n in keys.items()})

    everything = sum((c[2] for c in chunks), collections.Counter())
    total = sum(everything.values())
    data = log.read_bytes()
    cases = []
    for _ in range(flips):
        offset, bit = rng.randrange(len(data)), rng.randrange(8)
        damaged = bytearray(data)
        damaged[offset] ^= 1 << bit
        bad, fixed = work / "damaged.mcap", work / "recovered.mcap"
        bad.write_bytes(damaged)
        fixed.unlink(missing_ok=True)
        info_rc = _run_cli(["log", "info", str(bad)])
        recover_rc = _run_cli(["log", "recover", str(bad), str(fixed)])
        hit = next((c for c in chunks if c[0] <= offset < c[1]), None)
        # A flipped bit of the compressed stream may still decompress to the same records
        # (the chunk's CRC matches): that chunk is intact, and recover should keep it.
        survived = hit is not None and _chunk_messages(bytes(damaged[hit[0]:hit[1]])) == hit[2]
        expected = by_topic(everything - hit[2] if hit and not survived else everything)
        got = recovered_messages(fixed) if recover_rc == 0 else collections.Counter()
        cases.append({"offset": offset, "in_chunk": hit is not None, "survived": survived,
                      "info_rc": info_rc,
                      "recover_rc": recover_rc, "kept": sum(got.values()),
                      "exact": got == expected})
    kept = [c["kept"] / total for c in cases]
    return {"log": log, "bytes": len(data), "chunks": len(chunks), "messages": total,
            "largest_chunk": max(sum(c[2].values()) for c in chunks), "cases": cases,
            "min_kept": min(kept), "mean_kept": sum(kept) / len(kept)}


def table(rows: list[tuple[float, dict]], command: str) -> str:
    lines = [
        "| log | size | chunks | messages (most in one chunk) | bits in a chunk (of them "
        "leaving it intact) | "
        "kept: fewest | kept: mean | exactly the intact chunks | `log info` exit 1 | "
        "`recover` failed |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for duration, r in rows:
        cases = r["cases"]
        lines.append(
            f"| {duration:g} s | {r['bytes'] / 2**20:.1f} MiB | {r['chunks']} | "
            f"{r['messages']} ({r['largest_chunk']}) | "
            f"{sum(c['in_chunk'] for c in cases)} of {len(cases)} "
            f"({sum(c['survived'] for c in cases)}) | "
            f"{100 * r['min_kept']:.2f} % | {100 * r['mean_kept']:.2f} % | "
            f"{sum(c['exact'] for c in cases)} of {len(cases)} | "
            f"{sum(c['info_rc'] == 1 for c in cases)} of {len(cases)} | "
            f"{sum(c['recover_rc'] != 0 for c in cases)} |")
    return "\n".join(lines) + f"\n\nMade by `{command}`.\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="swingup", help="scenario to record (swingup)")
    parser.add_argument("--durations", type=float, nargs="+", default=[20.0, 120.0],
                        help="log durations [s] (20 120)")
    parser.add_argument("--flips", type=int, default=50, help="single-bit cases per log (50)")
    parser.add_argument("--seed", type=int, default=0, help="random seed of the offsets (0)")
    parser.add_argument("--out", type=Path, help="write the markdown table here too")
    args = parser.parse_args(argv)
    rng = random.Random(args.seed)
    work = Path(tempfile.mkdtemp(prefix="bitflip-"))
    try:
        rows = []
        for duration in args.durations:
            log = record_log(args.scenario, duration, work / f"run-{duration:g}s")
            rows.append((duration, study(log, args.flips, rng, work)))
    finally:
        shutil.rmtree(work, ignore_errors=True)
    command = "python scripts/log_bitflip_study.py " + " ".join(
        argv if argv is not None else sys.argv[1:])
    text = table(rows, command.strip())
    print(text, end="")
    if args.out is not None:
        args.out.write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())

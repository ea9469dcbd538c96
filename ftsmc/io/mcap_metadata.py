"""The records that say what a run's MCAP log holds and how it was written: the run's metadata
(what ran and how to run it again, written when the log starts), the writing library's name in
the header, and the chunk compressors (:mod:`ftsmc.io.mcap_log`)."""

from __future__ import annotations

import datetime
import functools
import hashlib
import json
from collections.abc import Sequence

from . import RunInfo, json_dumps
from .topics import JointStateTopic

__all__ = ["compressor", "library_name", "start_metadata"]


@functools.cache
def library_name() -> str:
    """The MCAP header's ``library``: ``ftsmc VERSION (ftsmc.io.mcap_log)`` (looked up once a
    process: the metadata lookup costs a millisecond or more of every log's start)."""
    import importlib.metadata as md  # noqa: PLC0415

    try:
        version = md.version("ftsmc")
    except md.PackageNotFoundError:
        version = "unknown"
    return f"ftsmc {version} (ftsmc.io.mcap_log)"


def compressor(name: str):
    """The chunk compressor of ``name`` (``zstd`` fast mode, ``lz4``, or ``none``: bytes)."""
    if name == "zstd":
        import zstandard  # noqa: PLC0415 - optional dependency of mcap

        return zstandard.ZstdCompressor(level=-1, write_checksum=True).compress
    if name == "lz4":
        import lz4.frame  # noqa: PLC0415

        return lz4.frame.compress
    return bytes


def start_metadata(
    fields: Sequence[str], topics: Sequence[JointStateTopic], info: RunInfo
) -> dict[str, dict[str, str]]:
    """The metadata records written at a log's start, by name: ``run`` (what ran, how to run
    it again), ``config``, ``gains`` and ``dependencies``."""
    xml_hash = (
        hashlib.sha256(info.model_xml.encode()).hexdigest() if info.model_xml is not None else ""
    )
    run = {
        "scenario": info.scenario,
        "seed": "" if info.seed is None else str(info.seed),
        "rerun_command": info.rerun_command,
        "package_version": info.package_version,
        "git_commit": info.git_commit,
        "model_xml_sha256": xml_hash,
        "fields": json.dumps(list(fields)),
        "topics": json.dumps({t.topic: list(t.names) for t in topics}),
        "mode_names": json.dumps({str(k): v for k, v in info.mode_names.items()}),
        "geometry": json_dumps(info.geometry),
        "control_period_s": "" if info.control_period_s is None else repr(info.control_period_s),
        "time_base": "log_time and header stamps = simulation time t in ns since t = 0",
        "created_utc": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
    }
    gains = {"json": json_dumps(info.gains)}
    gains.update({str(k): json_dumps(v) for k, v in info.gains.items()})
    return {
        "run": run,
        "config": {"json": json_dumps(info.config)},
        "gains": gains,
        "dependencies": {str(k): str(v) for k, v in info.dependencies.items()},
    }

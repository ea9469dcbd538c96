"""The rerun-sdk API the project calls exists in the installed release.

When a new rerun-sdk changes a call the project makes, this file fails by name (one line per
call) instead of every Rerun path failing deep inside a user's run.
"""

from __future__ import annotations

import json

import pytest
import rerun
from packaging.requirements import Requirement

from ftsmc.errors import ConfigError
from ftsmc.io.rerun_api import (
    RERUN_MODULES,
    ApiCall,
    api_mismatches,
    check_rerun_api,
    rerun_calls,
    rerun_requirement,
)


def test_every_rerun_call_of_the_project_exists_in_the_installed_rerun_sdk():
    problems = api_mismatches()
    assert problems == [], "rerun-sdk " + rerun.__version__ + " breaks:\n" + "\n".join(problems)


def test_the_installed_rerun_sdk_is_in_the_rerun_requirement():
    requirement = Requirement(rerun_requirement())
    assert requirement.name == "rerun-sdk"
    assert requirement.specifier.contains(rerun.__version__), (rerun.__version__, requirement)


def test_the_scan_sees_the_calls_of_every_rerun_module_with_their_keywords():
    calls = rerun_calls()
    assert {c.where.split(":")[0] for c in calls} == set(RERUN_MODULES)
    time_panel = [c for c in calls if c.path == "rerun.blueprint.TimePanel"]
    assert time_panel and set(time_panel[0].keywords) == {"state", "timeline"}
    assert any(c.path == "rerun.RecordingStream.send_columns" for c in calls)


def test_a_removed_keyword_or_name_is_reported_with_its_place():
    gone = [ApiCall("blueprint.py:1", "rerun.blueprint.TimePanel", ("play_state", "state")),
            ApiCall("rerun_live.py:2", "rerun.NoSuchArchetype", ())]
    assert api_mismatches(gone) == [
        "blueprint.py:1: rerun.blueprint.TimePanel() takes no keyword play_state",
        "rerun_live.py:2: rerun.NoSuchArchetype does not exist",
    ]
    with pytest.raises(ConfigError, match=r"rerun-sdk must satisfy rerun-sdk.*play_state"):
        check_rerun_api(gone)


def test_the_cached_scan_is_the_scan_and_follows_the_sources(tmp_path, monkeypatch):
    from ftsmc.io import rerun_api

    cache = rerun_api._scan_cache_path()
    assert cache is not None and cache.parent.name == "__pycache__"
    rerun_api._own_mismatches.cache_clear()
    fresh = tuple(api_mismatches())
    assert rerun_api._own_mismatches() == fresh  # written or read back
    assert cache.exists() and tuple(json.loads(cache.read_text())) == fresh
    # Another source (size, mtime) or another rerun-sdk version: another cache entry.
    copy = tmp_path / "io"
    copy.mkdir()
    for name in RERUN_MODULES:
        (copy / name).write_text((cache.parent.parent / name).read_text() + "\n")
    monkeypatch.setattr(rerun_api, "__file__", str(copy / "rerun_api.py"))
    moved = rerun_api._scan_cache_path()
    assert moved is not None and moved.name != cache.name

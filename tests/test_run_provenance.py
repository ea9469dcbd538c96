"""The run's git provenance: HEAD's hash, +dirty for a changed tracked file, unknown otherwise."""

import shutil
import subprocess

import pytest

from ftsmc import io

pytestmark = pytest.mark.skipif(shutil.which("git") is None, reason="no git")


def _git(repo, *args) -> str:
    return subprocess.run(["git", "-C", str(repo), "-c", "user.name=t", "-c",
                           "user.email=t@example.invalid", *args], capture_output=True,
                          text=True, check=True).stdout.strip()


def test_the_commit_is_heads_hash_and_dirty_only_for_a_changed_tracked_file(tmp_path):
    assert io.git_commit_of(tmp_path) == "unknown"  # not a repository
    _git(tmp_path, "init", "-q")
    assert io.git_commit_of(tmp_path) == "unknown"  # no commit yet
    (tmp_path / "a.txt").write_text("1\n")
    _git(tmp_path, "add", "a.txt")
    _git(tmp_path, "commit", "-q", "-m", "one")
    head = _git(tmp_path, "rev-parse", "HEAD")
    assert io.git_commit_of(tmp_path) == head
    (tmp_path / "untracked.txt").write_text("x\n")  # untracked files do not count
    assert io.git_commit_of(tmp_path) == head
    (tmp_path / "a.txt").write_text("2\n")
    assert io.git_commit_of(tmp_path) == head + "+dirty"


def test_the_process_versions_are_looked_up_once_and_handed_out_as_copies(monkeypatch):
    """collect_versions looks the packages and the commit up once a process (they describe
    the code it imported; the lookups cost every logged run 20-30 ms); a caller that changes
    the dict it got changes nobody else's."""
    first = io.collect_versions()
    calls = []
    monkeypatch.setattr(io, "git_commit_of", lambda repo: calls.append(repo) or "changed")
    first["dependencies"]["numpy"] = "0.0"
    first["git_commit"] = "edited"
    again = io.collect_versions()
    assert calls == []  # not looked up again
    assert again["git_commit"] != "edited" and again["dependencies"]["numpy"] != "0.0"
    assert again == io.collect_versions()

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

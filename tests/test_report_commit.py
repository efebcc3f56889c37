"""The commit a report names: dirty only when the package's own source has uncommitted changes."""

import shutil
import subprocess
from pathlib import Path

import pytest

from multiscope.experiments import report


def _git(cwd, *args):
    subprocess.run(["git", *args], cwd=cwd, check=True, capture_output=True, text=True)


@pytest.mark.skipif(shutil.which("git") is None, reason="needs git")
def test_changes_outside_the_package_leave_the_commit_clean_and_a_source_change_marks_it(tmp_path, monkeypatch):
    root = tmp_path / "repo"
    package = root / "src" / "multiscope" / "experiments"
    package.mkdir(parents=True)
    source = package / "report.py"
    source.write_text("# the code\n")
    results = root / "docs" / "results"
    results.mkdir(parents=True)
    (results / "REPORT.md").write_text("old\n")
    _git(root, "init", "-q")
    _git(root, "-c", "user.name=t", "-c", "user.email=t@t", "add", ".")
    _git(root, "-c", "user.name=t", "-c", "user.email=t@t", "commit", "-q", "-m", "start")
    head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True).stdout.strip()
    monkeypatch.setattr(report, "__file__", str(source))
    (results / "REPORT.md").write_text("new\n")  # a reproduction's output
    assert report.git_commit() == head
    source.write_text("# changed code\n")
    assert report.git_commit() == head + "-dirty"

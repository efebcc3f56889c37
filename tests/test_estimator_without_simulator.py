"""The estimator imports and runs where PyBullet is not installed."""

import json
import subprocess
import sys
import textwrap

import pytest


def test_estimate_runs_with_pybullet_blocked(tmp_path):
    pytest.importorskip("pybullet")
    from multiscope.cli import main

    assert main(["simulate", "--tool", "pawl", "--seed", "2", "--random-offset", "--aim", "truth",
                 "--out", str(tmp_path)]) == 0
    (tmp_path / "truth.json").unlink()  # the estimator must not need it either
    script = textwrap.dedent(f"""
        import importlib.abc, json, sys

        class NoPyBullet(importlib.abc.MetaPathFinder):
            def find_spec(self, name, path=None, target=None):
                if name.split(".")[0] in ("pybullet", "pybullet_data"):
                    raise ImportError("pybullet is blocked in this test")
                return None

        sys.meta_path.insert(0, NoPyBullet())
        from multiscope.cli import main
        code = main(["estimate", {str(tmp_path / "episode.json")!r}, "--out", {str(tmp_path / "r.json")!r},
                     "--particles", "12", "--use-actions", "1,2"])
        assert not any(m.split(".")[0] in ("pybullet", "pybullet_data") for m in sys.modules), "pybullet was imported"
        assert not any(m.startswith("multiscope.sim") for m in sys.modules), "the simulator package was imported"
        sys.exit(code)
    """)
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    result = json.loads((tmp_path / "r.json").read_text())
    assert result["format"] == "multiscope.estimate" and len(result["steps"]) == 2
    assert all(len(step["tool"]["estimate"]) == 3 for step in result["steps"])

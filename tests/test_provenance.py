"""``provenance.git_commit``: -dirty for a changed source file, not for regenerated results."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

from sats_jax import provenance

GIT = shutil.which("git")


def _git(repo: Path, *args: str) -> str:
  return subprocess.run(["git", *args], cwd=repo, capture_output=True, text=True, check=True).stdout.strip()


@pytest.mark.skipif(GIT is None, reason="needs git")
def test_dirty_for_code_not_for_outputs(tmp_path, monkeypatch):
  repo = tmp_path / "repo"
  for path in ("sats_jax/x.py", "experiments/results/car.json", "benchmarks/results/b.json", "docs/results.md",
               "README.md", "sats_jax/assets/gm/calibration.json"):
    (repo / path).parent.mkdir(parents=True, exist_ok=True)
    (repo / path).write_text("0\n")
  _git(repo, "init", "-q")
  _git(repo, "add", "-A")
  _git(repo, "-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "init")
  head = _git(repo, "rev-parse", "HEAD")
  monkeypatch.setattr(provenance, "ROOT", repo)
  monkeypatch.delenv("SATS_GIT_COMMIT", raising=False)
  assert provenance.git_commit() == head
  for path in ("experiments/results/car.json", "benchmarks/results/b.json", "docs/results.md", "README.md"):
    (repo / path).write_text("1\n")
  (repo / "experiments/results/new.json").write_text("{}\n")   # untracked
  assert provenance.git_commit() == head
  for path in ("sats_jax/x.py", "sats_jax/assets/gm/calibration.json"):
    (repo / path).write_text("1\n")
    assert provenance.git_commit() == head + "-dirty"
    _git(repo, "checkout", "--", path)


def test_the_command_carries_no_path_of_this_machine(monkeypatch, tmp_path):
  root = provenance.ROOT
  monkeypatch.setattr("sys.argv", [str(root / "benchmarks/dataset_generation.py"), "--instances", "500", "--out",
                                   str(tmp_path / "out" / "g.json"), f"--data={root / 'out/data/gm'}", "--x=/",
                                   f"gm={root / 'sats_jax/assets/gm'}", "a=b"])
  assert provenance.command() == ("python benchmarks/dataset_generation.py --instances 500 --out .../g.json "
                                  "--data=out/data/gm --x=/ gm=sats_jax/assets/gm a=b")
  monkeypatch.setattr("sys.argv", ["/usr/local/bin/sats", "train", "--workdir", "rel/dir"])
  assert provenance.command() == "sats train --workdir rel/dir"

"""The CLI's persistent compilation cache: where it goes, that it is written and used."""

import os
import subprocess
import sys
from pathlib import Path

from sats_jax import xla_cache


def test_cache_dir_follows_the_environment(tmp_path):
  assert xla_cache.cache_dir({"SATS_XLA_CACHE": str(tmp_path / "c")}) == tmp_path / "c"
  for off in ("off", "0", "None", " false "):
    assert xla_cache.cache_dir({"SATS_XLA_CACHE": off}) is None
  assert xla_cache.cache_dir({"XDG_CACHE_HOME": str(tmp_path)}) == tmp_path / "sats_jax" / "xla"
  assert xla_cache.cache_dir({}) == Path.home() / ".cache" / "sats_jax" / "xla"


def test_enable_off_touches_nothing():
  assert xla_cache.enable({"SATS_XLA_CACHE": "off"}) is None


_PROGRAM = """
import sys, jax, jax.numpy as jnp
from sats_jax import xla_cache
print(xla_cache.enable(min_compile_s=0.0))
f = jax.jit(lambda x: jnp.sin(x) @ jnp.cos(x).T + x.sum())
print(float(f(jnp.ones((8, 8))).sum()))
"""


def _run(env):
  out = subprocess.run([sys.executable, "-c", _PROGRAM], env=env, capture_output=True, text=True, timeout=120)
  assert out.returncode == 0, out.stderr
  return out.stdout.split()


def test_a_second_process_reads_what_the_first_wrote(tmp_path):
  env = {**os.environ, "JAX_PLATFORMS": "cpu", "SATS_XLA_CACHE": str(tmp_path / "xla")}
  path, value = _run(env)
  assert path == str(tmp_path / "xla")
  entries = sorted(p.name for p in (tmp_path / "xla").iterdir())
  assert entries, "the first process wrote no cache entry"
  stamps = {p.name: p.stat().st_mtime_ns for p in (tmp_path / "xla").iterdir()}
  assert _run(env) == [path, value]                            # same answer from the cached program
  assert sorted(p.name for p in (tmp_path / "xla").iterdir()) == entries   # no new entry: it was a hit
  assert all(p.stat().st_mtime_ns == stamps[p.name] for p in (tmp_path / "xla").iterdir())


def test_an_unwritable_cache_folder_leaves_the_cache_off(tmp_path, capsys):
  blocker = tmp_path / "file"
  blocker.write_text("not a folder")
  assert xla_cache.enable({"SATS_XLA_CACHE": str(blocker / "xla")}) is None
  assert "compilation cache off" in capsys.readouterr().out

"""The CLI's persistent compilation cache: where it goes, that it is written and read."""

import json
import os
from pathlib import Path
import subprocess
import sys

import jax

from sats_jax import cli
from sats_jax import xla_cache

ROOT = Path(__file__).resolve().parent.parent


def test_cache_dir_follows_the_environment(tmp_path):
  assert xla_cache.cache_dir({"SATS_XLA_CACHE": str(tmp_path / "c")}) == tmp_path / "c"
  for off in ("off", "0", "None", " false ", "no"):
    assert xla_cache.cache_dir({"SATS_XLA_CACHE": off}) is None
  assert xla_cache.cache_dir({"XDG_CACHE_HOME": str(tmp_path)}) == tmp_path / "sats_jax" / "xla"
  assert xla_cache.cache_dir({}) == Path.home() / ".cache" / "sats_jax" / "xla"


def test_enable_off_leaves_jax_alone():
  before = jax.config.jax_compilation_cache_dir
  assert xla_cache.enable({"SATS_XLA_CACHE": "off"}) is None
  assert jax.config.jax_compilation_cache_dir == before


def test_the_cli_turns_it_on_first(monkeypatch, tmp_path):
  calls = []
  monkeypatch.setattr(xla_cache, "enable", lambda *a, **k: calls.append(1))
  assert cli.main(["datasets", "stats", str(tmp_path / "missing")]) == 2   # bad input, after enable
  assert calls == [1]


# One process: turns the cache on, compiles one program, prints the folder, the answer
# and how many compiles were served from the cache (JAX's own monitoring event).
_PROGRAM = """
import json, jax, jax.numpy as jnp
from jax import monitoring
from sats_jax import xla_cache
hits = []
monitoring.register_event_listener(lambda name, **kw: hits.append(1) if name == "/jax/compilation_cache/cache_hits" else None)
path = xla_cache.enable(min_compile_s=0.0)
f = jax.jit(lambda x: jnp.sin(x) @ jnp.cos(x).T + x.sum())
print(json.dumps({"path": str(path), "value": float(f(jnp.ones((8, 8))).sum()), "hits": len(hits)}))
"""


def _run(env):
  out = subprocess.run([sys.executable, "-c", _PROGRAM], env=env, capture_output=True, text=True, timeout=120)
  assert out.returncode == 0, out.stderr
  return json.loads(out.stdout.strip().splitlines()[-1])


def test_a_second_process_reads_what_the_first_wrote(tmp_path):
  env = {**os.environ, "JAX_PLATFORMS": "cpu", "SATS_XLA_CACHE": str(tmp_path / "xla"),
         "PYTHONPATH": os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH")) if p)}
  first = _run(env)
  assert first["path"] == str(tmp_path / "xla") and first["hits"] == 0
  assert any((tmp_path / "xla").iterdir()), "the first process wrote no cache entry"
  second = _run(env)
  assert second["hits"] >= 1, "the second process compiled again instead of reading the cache"
  assert second["value"] == first["value"]


def test_an_unusable_cache_folder_leaves_the_cache_off(tmp_path, capsys):
  blocker = tmp_path / "file"
  blocker.write_text("not a folder")
  before = jax.config.jax_compilation_cache_dir
  assert xla_cache.enable({"SATS_XLA_CACHE": str(blocker / "xla")}) is None
  err = capsys.readouterr()
  assert "compilation cache off" in err.err and err.out == ""
  assert jax.config.jax_compilation_cache_dir == before

"""Test-session settings: the tests do not write to the user's compilation cache; no JAX array reaches approx."""

import os
import sys

import pytest

os.environ["SATS_XLA_CACHE"] = "off"   # sats_jax.xla_cache: the CLI's persistent cache (tests opt in)


def _holds_jax_array(value) -> bool:
  jax = sys.modules.get("jax")
  if jax is None:
    return False
  if isinstance(value, jax.Array):
    return True
  if isinstance(value, dict):
    return any(_holds_jax_array(v) for v in value.values())
  return isinstance(value, (list, tuple)) and any(_holds_jax_array(v) for v in value)


_approx = pytest.approx


def _approx_without_jax(expected, *args, **kwargs):
  """``pytest.approx``, refusing a JAX array on every pytest version (9 fails on one: it reads ``expected.flat``)."""
  if _holds_jax_array(expected):
    raise TypeError("pytest.approx got a JAX array: compare arrays with np.testing.assert_allclose, "
                    "scalars as float(...)")
  return _approx(expected, *args, **kwargs)


pytest.approx = _approx_without_jax


@pytest.fixture(autouse=True, scope="module")
def _release_compiled_programs():
  """After each test module, drop JAX's compiled programs (``jax.clear_caches``).

  Each program XLA compiles for the CPU keeps a few memory mappings of its own; in one process running the
  whole suite they added up past Linux's ``vm.max_map_count`` (65,530), and the next compile then died in
  XLA with a segmentation fault, late in the run, in whichever test compiled then.  A module's programs
  are of no use to the next module's tests.
  """
  yield
  jax = sys.modules.get("jax")
  if jax is not None:
    jax.clear_caches()
    import gc  # pylint: disable=g-import-not-at-top
    gc.collect()

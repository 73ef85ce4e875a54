"""Test-session settings: the tests do not write to the user's compilation cache."""

import os

os.environ["SATS_XLA_CACHE"] = "off"   # sats_jax.xla_cache: the CLI's persistent cache (tests opt in)

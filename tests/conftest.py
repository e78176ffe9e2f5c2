"""Shared test configuration.  Keep it small: other test files add their own fixtures."""

import jax
from hypothesis import settings

import navjax  # noqa: F401  (turns on jax_enable_x64)

jax.config.update("jax_numpy_dtype_promotion", "standard")

# JIT compilation makes the first example of a test slow, so no per-example deadline.
settings.register_profile("ci", deadline=None)
settings.load_profile("ci")

"""Shared set-up for the CPU test suite: one persistent jax compilation cache for the whole run
and one compiled (vmapped) reset/step per environment, mode and precision."""

from __future__ import annotations

import functools
import os
import pathlib

import jax
import numpy as np
import pytest

from envs.fidelity import Batched
from envs.reference import GYM_IDS  # noqa: F401 - re-exported for the tests

_CACHE = os.environ.get("JAX_COMPILATION_CACHE_DIR",
                        str(pathlib.Path(__file__).resolve().parent.parent / ".jax_cache"))
jax.config.update("jax_compilation_cache_dir", _CACHE)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
jax.config.update("jax_persistent_cache_min_entry_size_bytes", -1)

ENV_NAMES = ("hopper", "walker2d", "ant")


# Precision is per process (jax's x64 flag cannot be mixed safely inside one process): the suite
# runs in float32, and the float64 parity tests run the same module again in a subprocess.
X64 = bool(jax.config.jax_enable_x64)
FLOAT = np.float64 if X64 else np.float32


@functools.lru_cache(maxsize=None)
def compiled(name: str, mode: str = "ctc", **overrides) -> Batched:
  """The env with its jitted, vmapped reset / reset_to / step, built once per session."""
  import envs
  return Batched(envs.make(name, mode=mode, **overrides))


@pytest.fixture(params=ENV_NAMES)
def env_name(request):
  return request.param

"""Shared set-up for the CPU test suite: one persistent jax compilation cache for the whole run
and one compiled (vmapped) reset/step per environment, mode and precision."""

from __future__ import annotations

import functools
import os
import pathlib
import subprocess
import sys
import tempfile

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

# The learner of the tiny command-line runs (train.py in test_cli, experiments/train_modes.py in
# test_experiments): one hopper config, so the runs compile its chunk and evaluation once.
TINY_CLI_LEARNER = ["--num-envs", "4", "--iterations-per-chunk", "25", "--batch-size", "16",
                    "--updates-per-step", "2", "--buffer-size", "1000", "--learning-starts", "100",
                    "--actor-hidden", "16", "16", "--critic-hidden", "16", "16", "--eval-envs", "2"]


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


# The float64 run (test_float64.py) starts as soon as the tests are collected, in its own process
# at the lowest CPU priority: its compiles then fill the cores the suite leaves idle, instead of
# adding their minutes at the end. The test that waits for it runs last.
FLOAT64_MODULES = ("test_parity.py", "test_mjx_contact.py")
_float64: dict = {}


def _start_float64() -> None:
  log = tempfile.TemporaryFile("w+")
  _float64["log"] = log
  _float64["proc"] = subprocess.Popen(
      [sys.executable, "-m", "pytest", *FLOAT64_MODULES, "-q", "-p", "no:cacheprovider"],
      env={**os.environ, "JAX_ENABLE_X64": "1"}, stdout=log, stderr=subprocess.STDOUT,
      cwd=os.path.dirname(os.path.abspath(__file__)), preexec_fn=lambda: os.nice(19))


def float64_result() -> tuple[int, str]:
  """(exit code, output) of the float64 run, started now if collection did not start it."""
  if "proc" not in _float64:
    _start_float64()
  code = _float64["proc"].wait()
  _float64["log"].seek(0)
  return code, _float64["log"].read()


def _is_float64_test(item) -> bool:
  return item.name == "test_parity_and_contact_frames_hold_in_float64"


def pytest_collection_modifyitems(session, config, items):
  items.sort(key=_is_float64_test)  # stable: the others keep their order


def pytest_collection_finish(session):
  if not (X64 or session.config.option.collectonly) and any(_is_float64_test(item) for item in session.items):
    _start_float64()


def pytest_sessionfinish(session):
  proc = _float64.get("proc")
  if proc is not None and proc.poll() is None:  # the suite stopped before the test waited for it
    proc.kill()
    proc.wait()

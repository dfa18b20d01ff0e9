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

# Record fields that vary from run to run: wall-clock seconds, and (TIMING) how the host split
# chunks into calls. Runs that must agree are compared without them.
WALL_CLOCK = ("time", "chunk_seconds", "steps_per_second", "eval_wall_seconds", "process_seconds")
TIMING = WALL_CLOCK + ("chunk_calls",)


def untimed(records: list[dict], fields: tuple[str, ...] = TIMING) -> list[dict]:
  return [{k: v for k, v in r.items() if k not in fields} for r in records]

# The learner of the tiny command-line runs (train.py in test_cli, experiments/paper/train_modes.py
# in test_experiments): one hopper config, so the runs compile its chunk and evaluation once.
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


# Side runs: modules run by their own pytest process, started as soon as the suite is collected
# and at the lowest CPU priority. MJX compiles use little more than one core, so the side runs'
# compiles fill the core the suite leaves idle instead of adding their minutes at the end. Each has
# a test in test_side_runs.py that waits for it, sorted last.
#   float64: jax's x64 flag cannot be mixed safely inside one process, so these modules run again
#     with JAX_ENABLE_X64=1 (in this process they run in float32).
#   float32: self-contained modules (they share no compiled program with the rest of the suite),
#     moved out of this process while their waiting test is collected; run alone, they run here.
SIDE_RUNS = {
    "float64": {"modules": ("envs/test_parity.py", "envs/test_mjx_contact.py"), "env": {"JAX_ENABLE_X64": "1"},
                "moved": False, "waiter": "test_parity_and_contact_frames_hold_in_float64"},
    "float32": {"modules": ("envs/test_mjx_linesearch.py", "test_notebook.py"), "env": {},
                "moved": True, "waiter": "test_line_search_and_notebook_pass_in_their_own_process"},
}
_WAITERS = {run["waiter"]: name for name, run in SIDE_RUNS.items()}  # waiting test -> side run
_side: dict = {}


def _start_side_run(name: str) -> None:
  run = SIDE_RUNS[name]
  log = tempfile.TemporaryFile("w+")
  proc = subprocess.Popen(
      [sys.executable, "-m", "pytest", *run["modules"], "-q", "-p", "no:cacheprovider"],
      env={**os.environ, **run["env"]}, stdout=log, stderr=subprocess.STDOUT,
      cwd=os.path.dirname(os.path.abspath(__file__)), preexec_fn=lambda: os.nice(19))
  _side[name] = (proc, log)


def side_run_result(name: str) -> tuple[int, str]:
  """(exit code, output) of side run ``name``, started now if collection did not start it."""
  if name not in _side:
    _start_side_run(name)
  proc, log = _side[name]
  code = proc.wait()
  log.seek(0)
  return code, log.read()


@pytest.hookimpl(trylast=True)  # after -k / -m: a deselected waiting test keeps its modules here
def pytest_collection_modifyitems(session, config, items):
  collected = {_WAITERS[item.name] for item in items if item.name in _WAITERS}
  if not X64:  # a float64 session skips the waiting tests, so it keeps every module
    moved = {pathlib.Path(m).name for name in collected if SIDE_RUNS[name]["moved"]
             for m in SIDE_RUNS[name]["modules"]}
    gone = [item for item in items if item.path.name in moved]
    if gone:
      config.hook.pytest_deselected(items=gone)
      items[:] = [item for item in items if item.path.name not in moved]
  items.sort(key=lambda item: item.name in _WAITERS)  # stable: the others keep their order


def pytest_collection_finish(session):
  if X64 or session.config.option.collectonly:
    return
  for name in dict.fromkeys(_WAITERS[item.name] for item in session.items if item.name in _WAITERS):
    _start_side_run(name)


def pytest_sessionfinish(session):
  for proc, _ in _side.values():
    if proc.poll() is None:  # the suite stopped before the test waited for it
      proc.kill()
      proc.wait()

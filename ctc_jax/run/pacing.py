"""Wall-clock pacing of the host loop: how many iterations (or evaluation decisions) one compiled
call runs, so that each call takes about ``target_seconds`` on whatever device runs it.

The compiled chunk and evaluation segment take their length as an argument (``train_chunk(state,
n)``, ``EvaluationSteps.advance(policy, carry, n)``), so changing it does not recompile. A call
that takes a few seconds keeps progress visible and lets Ctrl-C act within a few seconds; the
result of the run does not depend on where the calls end.
"""

from __future__ import annotations

import os
import signal
import sys
import time
from typing import Any, Callable, Optional

import jax


_IMPORTED = time.monotonic()


def process_seconds() -> float:
  """Seconds since this process started (its start time in /proc on Linux, so Python's and jax's
  imports count; elsewhere, since this module was imported)."""
  try:
    with open("/proc/self/stat") as f:
      start_ticks = float(f.read().rsplit(")", 1)[1].split()[19])  # field 22: starttime
    with open("/proc/uptime") as f:
      uptime = float(f.read().split()[0])
    return max(uptime - start_ticks / os.sysconf("SC_CLK_TCK"), 0.0)
  except (OSError, ValueError, IndexError):
    return time.monotonic() - _IMPORTED


def timed(fn: Callable, *args) -> tuple[Any, float]:
  """``fn(*args)`` run to completion (its outputs ready on the device) and the wall seconds it
  took: the one timer of the host loop and the benchmarks."""
  start = time.perf_counter()
  out = jax.block_until_ready(fn(*args))
  return out, time.perf_counter() - start


def call_boundary(iteration: int, iterations_per_chunk: int, iterations: int, eval_every: int,
                  first_update: int) -> int:
  """The next iteration a training call must stop at: the end of the chunk, an evaluation (every
  ``eval_every`` iterations; 0: none) or the first gradient step (the cost per iteration changes
  there)."""
  end = min((iteration // iterations_per_chunk + 1) * iterations_per_chunk, iterations)
  if eval_every:
    end = min(end, (iteration // eval_every + 1) * eval_every)
  return first_update if iteration < first_update < end else end


class Pacer:
  """Sizes each call from the measured time per unit of the calls before it.

  ``target_seconds = 0`` turns pacing off: every call runs ``max_units``. Otherwise the first
  call runs ``first`` units, and each later one ``target_seconds`` / (seconds per unit measured last),
  at most ``growth`` times the previous size and within [1, ``max_units``].
  """

  def __init__(self, target_seconds: float, max_units: int, first: int = 4, growth: float = 4.0):
    if not target_seconds >= 0:
      raise ValueError(f"target_seconds must be >= 0, got {target_seconds}")
    if max_units < 1:
      raise ValueError(f"max_units must be >= 1, got {max_units}")
    self.target_seconds, self.max_units, self.growth = target_seconds, max_units, growth
    self.first = max(1, min(first, max_units))
    self.current = self.first if target_seconds else max_units

  def size(self, remaining: int) -> int:
    """Units for the next call, at most ``remaining`` (the distance to the next boundary)."""
    return max(1, min(self.current, remaining))

  def observe(self, units: int, seconds: float) -> None:
    """Records that the last call ran ``units`` in ``seconds``."""
    if not self.target_seconds or units < 1:
      return
    per_unit = max(seconds, 1e-6) / units
    wanted = int(self.target_seconds / per_unit)
    self.current = max(1, min(wanted, int(self.current * self.growth), self.max_units))

  def restart(self) -> None:
    """Back to the first size (the cost per unit is about to change, e.g. gradient steps start)."""
    if self.target_seconds:
      self.current = self.first


class Interrupts:
  """First SIGINT or SIGTERM (what schedulers send before they kill): finish the compiled call in
  flight, then stop (checkpoint, exit 130 or 143). A second: abort."""

  SIGNALS = (signal.SIGINT, signal.SIGTERM)

  def __init__(self):
    self.requested = False
    self.signum: Optional[int] = None

  @property
  def exit_code(self) -> int:
    """128 + the signal's number, the shell's convention: 130 for SIGINT, 143 for SIGTERM."""
    return 128 + int(self.signum or signal.SIGINT)

  def _handle(self, signum, frame):
    if self.requested:
      raise KeyboardInterrupt
    self.requested, self.signum = True, signum
    name = "interrupt" if signum == signal.SIGINT else signal.Signals(signum).name
    print(f"\n{name}: stopping after the call in flight (about --chunk-seconds; again to abort)",
          file=sys.stderr, flush=True)

  def __enter__(self) -> "Interrupts":
    self._previous = {sig: signal.signal(sig, self._handle) for sig in self.SIGNALS}
    return self

  def __exit__(self, *exc) -> None:
    for sig, handler in self._previous.items():
      signal.signal(sig, handler)

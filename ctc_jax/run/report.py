"""What a run prints when it ends: the last evaluation, the budget's verdict in the constrained mode
and the time to each return threshold (``summary``), and the formatting the progress bar shares."""

from __future__ import annotations

import math

import jax
import numpy as np


def mean(value):
  return float(np.mean(value)) if isinstance(value, (np.ndarray, jax.Array)) else value


def fmt(value, spec: str) -> str:
  return "-" if value is None or (isinstance(value, float) and not math.isfinite(value)) \
      else format(value, spec)


HELD = 0.97
"""A chunk holds the budget when its mean decision time is at least this share of Δ."""


def budget_verdict(chunks: list[tuple[int, float]], target: float, budget: int) -> str:
  """One line: whether every chunk after the first quarter of the ``budget`` (env steps) held
  ``HELD``·Δ (``chunks``: each one's env steps and lowest seed's mean decision time)."""
  after = [dt for steps, dt in chunks if steps > budget / 4]
  if not after:
    return f"budget Δ = {target:g} s: no chunk after the first quarter yet"
  below = sum(dt < HELD * target for dt in after)
  verdict = "held by every chunk" if not below else f"missed by {below} of {len(after)} chunks"
  return (f"budget Δ = {target:g} s (mean decision time ≥ {HELD}·Δ after the first quarter): {verdict}, "
          f"lowest {min(after) / target:.3f}·Δ")


def summary(setup, runner, env_steps: int, saved, reached: dict, interrupted: bool) -> list[str]:
  """The lines a finished (or interrupted) run prints, after its curves are drawn."""
  ev, cfg = runner.last_eval, setup.config
  seeds = f" (mean of {setup.num_seeds} seeds)" if setup.num_seeds > 1 else ""
  lines = [f"{'interrupted' if interrupted else 'done'}: {env_steps} env steps, last{seeds} "
           f"eval return {fmt(ev.get('eval_return'), '.2f')}, decisions/episode "
           f"{fmt(ev.get('eval_decisions'), '.1f')}, mean decision time "
           f"{fmt(ev.get('eval_decision_dt'), '.4f')} s; checkpoint {saved} in {setup.run_dir}"]
  if runner.target is not None:
    lines.append(budget_verdict(runner.chunk_decision_dt, runner.target, cfg.trained_env_steps))
  if reached:
    every = "every seed's " if setup.num_seeds > 1 else ""
    lines.append(f"first {every}evaluation at or above: " + ", ".join(
        f"{threshold} at {seconds:.0f} s ({steps / 1e6:.2f}M env steps)"
        for threshold, (steps, seconds) in reached.items()))
  return lines

"""What a run prints when it ends: the last evaluation, the budget's verdict in the constrained mode
and the time to each return threshold (``summary``, printed by ``finish``), and the progress bar's
text (``bar_text``)."""

from __future__ import annotations

import math
import sys

import jax
import numpy as np
from tqdm import tqdm

from ctc_jax.run.plot import plot_run


def mean(value):
  return float(np.mean(value)) if isinstance(value, (np.ndarray, jax.Array)) else value


def fmt(value, spec: str) -> str:
  return "-" if value is None or (isinstance(value, float) and not math.isfinite(value)) \
      else format(value, spec)


def bar_text(last_eval: dict, record: dict, target, train_rate, pending) -> str:
  """The progress bar's postfix: the last evaluation, the latest training metrics, Δ, the last
  training call's own rate (the bar's rate also counts the evaluation segments between calls) and
  the evaluation in progress (``pending``: its env steps, decisions done and decisions in all)."""
  text = (f"eval_ret={fmt(last_eval.get('eval_return'), '.1f')} "
          f"({fmt(last_eval.get('eval_wall_seconds'), '.0f')}s) "
          f"ret={fmt(record.get('episode_return'), '.1f')} "
          f"dt={fmt(record.get('decision_dt'), '.4f')}s"
          f"{'' if target is None else f' (Δ={target:.4g}s)'} λ={fmt(record.get('lam'), '.3g')}")
  if train_rate is not None:
    text += f" train={tqdm.format_sizeof(train_rate)}step/s"
  if pending is not None:
    text += f" | evaluating step {pending[0]}: {pending[1]}/{pending[2]} decisions"
  return text


HELD = 0.97
"""A chunk holds the budget when its mean decision time is at least this share of Δ."""


def budget_verdict(chunks: list[tuple[int, float]], target: float, budget: int, name=None) -> str:
  """One line: whether every chunk after the first quarter of the ``budget`` (env steps) held
  ``HELD``·Δ (``chunks``: each one's env steps and lowest seed's mean decision time; under
  contextual Δ its mean n·δ/Δ against ``target`` 1, and ``name`` says the range)."""
  name = name or f"Δ = {target:g} s"
  after = [dt for steps, dt in chunks if steps > budget / 4]
  if not after:
    return f"budget {name}: no chunk after the first quarter yet"
  below = sum(dt < HELD * target for dt in after)
  verdict = "held by every chunk" if not below else f"missed by {below} of {len(after)} chunks"
  return (f"budget {name} (mean decision time ≥ {HELD}·Δ after the first quarter): {verdict}, "
          f"lowest {min(after) / target:.3f}·Δ")


def summary(setup, runner, env_steps: int, saved, reached: dict, interrupted: bool) -> list[str]:
  """The lines a finished (or interrupted) run prints, after its curves are drawn."""
  ev, cfg = runner.last_eval, setup.config
  seeds = f" (mean of {setup.num_seeds} seeds)" if setup.num_seeds > 1 else ""
  lines = [f"{'interrupted' if interrupted else 'done'}: {env_steps} env steps, last{seeds} "
           f"eval return {fmt(ev.get('eval_return'), '.2f')}, decisions/episode "
           f"{fmt(ev.get('eval_decisions'), '.1f')}, mean decision time "
           f"{fmt(ev.get('eval_decision_dt'), '.4f')} s; checkpoint {saved} in {setup.run_dir}"]
  context = setup.spec.context
  if runner.target is not None:
    name = None if context is None else f"of each episode, its Δ in [{context.lo:g}, {context.hi:g}] s"
    lines.append(budget_verdict(runner.chunk_decision_dt, runner.target, cfg.trained_env_steps, name))
  if reached:
    every = "every seed's " if setup.num_seeds > 1 else ""
    lines.append(f"first {every}evaluation at or above: " + ", ".join(
        f"{threshold} at {seconds:.0f} s ({steps / 1e6:.2f}M env steps)"
        for threshold, (steps, seconds) in reached.items()))
  return lines


def finish(setup, runner, env_steps: int, saved, reached: dict, interrupted: bool) -> None:
  """A run's end on the terminal: curves.png drawn, a warning if the chunk was traced again, the
  ``summary`` lines and, after an interrupt, how to resume."""
  try:
    plot_run(setup.run_dir)
  except Exception as e:  # noqa: BLE001 - the run itself is done and saved
    print(f"warning: could not draw curves.png: {e}", file=sys.stderr)
  if runner.traces > 1:
    print(f"warning: train_chunk was traced {runner.traces} times (expected 1)", file=sys.stderr)
  for line in summary(setup, runner, env_steps, saved, reached, interrupted):
    print(line, flush=True)
  if interrupted:
    print(f"resume with: python train.py --resume {setup.run_dir}", flush=True)

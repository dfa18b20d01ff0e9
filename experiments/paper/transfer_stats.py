"""The statistics of policy_transfer.py: Welch's interval of a difference of means per seed, the
pooled interval over seeds, and the verdicts (two-sided ``verdict``, one-sided ``no_worse``)."""

from __future__ import annotations

import math

import numpy as np
from scipy import stats


def welch_interval(a: np.ndarray, b: np.ndarray) -> tuple[float, float, float]:
  """Mean of a − b and its Welch 95 % interval (half-width); NaN when a sample has < 2 values."""
  diff = float(np.mean(a) - np.mean(b))
  va, vb = np.var(a, ddof=1) / len(a), np.var(b, ddof=1) / len(b)
  if len(a) < 2 or len(b) < 2:
    return diff, math.nan, math.nan
  se = math.sqrt(va + vb)
  if se == 0:
    return diff, 0.0, math.inf
  dof = (va + vb) ** 2 / (va ** 2 / (len(a) - 1) + vb ** 2 / (len(b) - 1))
  half = float(stats.t.ppf(0.975, dof) * se)
  return diff, half, dof


def pooled_interval(sim: np.ndarray, base: np.ndarray, level: float = 0.975
                    ) -> tuple[float, float, float]:
  """Mean over seeds of (sim − base) per-seed mean differences, the half-width of its interval at
  one-sided ``level`` (Welch–Satterthwaite degrees of freedom over the 2·seeds samples), and the
  degrees of freedom. ``sim`` and ``base`` are (seeds, episodes)."""
  seeds = sim.shape[0]
  diff = float(np.mean(sim.mean(1) - base.mean(1)))
  parts = [np.var(x, axis=1, ddof=1) / x.shape[1] / seeds ** 2 for x in (sim, base)]
  parts = np.concatenate(parts)
  counts = np.concatenate([np.full(seeds, sim.shape[1]), np.full(seeds, base.shape[1])])
  se = math.sqrt(float(parts.sum()))
  if se == 0 or np.any(counts < 2):
    return diff, (0.0 if se == 0 else math.nan), math.inf
  dof = float(parts.sum() ** 2 / np.sum(parts ** 2 / (counts - 1)))
  return diff, float(stats.t.ppf(level, dof) * se), dof


def no_worse(diff: float, half: float, bound: float) -> str:
  """One-sided: holds if diff − half > −bound, fails if diff + half < −bound."""
  if not math.isfinite(half):
    return "not established"
  if diff - half > -bound:
    return "holds"
  if diff + half < -bound:
    return "fails"
  return "not established"


def pooled_comparison(sim: np.ndarray, base: np.ndarray, margin: float) -> dict:
  """The pooled row of one simulator against the training one (module docstring)."""
  bound = margin * abs(float(base.mean()))
  diff, half, dof = pooled_interval(sim, base)
  _, half_one, _ = pooled_interval(sim, base, level=0.95)
  return {"mean": float(sim.mean()), "trained_sim_mean": float(base.mean()), "difference": diff,
          "ci95_half_width": half, "one_sided95_half_width": half_one, "dof": dof, "bound": bound,
          "within": verdict(diff, half, bound), "no_worse": no_worse(diff, half_one, bound)}


def verdict(diff: float, half: float, bound: float) -> str:
  if not math.isfinite(half):
    return "not established"
  if abs(diff) + half <= bound:
    return "holds"
  if abs(diff) - half > bound:
    return "fails"
  return "not established"

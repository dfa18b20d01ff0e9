"""The deployed policy's action: tanh(mean) torques, the time action by ``TrainConfig.eval_time_action``
(the stochastic policy's expected δ, or tanh(mean)), and the budget guard that lengthens a decision
just enough to keep the mean decision time of an episode (or a chunk, in training) at or above Δ."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from ctc_jax.sac.config import TrainConfig
from ctc_jax.sac.distributions import ActionDistribution


_NODES, _WEIGHTS = np.polynomial.hermite.hermgauss(16)


def expected_sim_dt(env_config, mean: jax.Array, log_std: jax.Array) -> jax.Array:
  """E[δ(tanh(x))] for x ~ N(mean, exp(log_std)): Gauss-Hermite quadrature with 16 nodes."""
  x = mean[..., None] + math.sqrt(2.0) * jnp.exp(log_std)[..., None] * _NODES
  sim_dt = env_config.sim_dt_from_action(jnp.tanh(x))
  return jnp.sum(sim_dt * _WEIGHTS, axis=-1) / math.sqrt(math.pi)


def deterministic_policy_action(env_config, rule: str, mean: jax.Array, log_std: jax.Array,
                                dist: ActionDistribution = ActionDistribution()):
  """The deployed action: tanh(mean) torques; the time action by ``rule`` (see
  ``TrainConfig.eval_time_action``; ``tanh_mean`` is a Beta time action's mode). Returns (action,
  n·δ under each rule (expected, tanh_mean))."""
  action = dist.deterministic(mean, log_std)
  if not env_config.learns_dt:
    return action, jnp.zeros((2, *action.shape[:-1]))
  n = env_config.frame_skip
  mean_t, log_std_t = env_config.time_action(mean), env_config.time_action(log_std)
  if dist.time is None:
    expected = expected_sim_dt(env_config, mean_t, log_std_t)
  else:  # a Beta time action: δ at its mean (ctc_jax/sac/distributions.py)
    expected = env_config.sim_dt_from_action(dist.mean_time_action(mean_t, log_std_t))
  rules = jnp.stack([n * expected, env_config.decision_dt(action)])
  if rule == "expected":
    action = env_config.with_time_action(action, env_config.action_from_sim_dt(expected))
  return action, rules


def held_target(env_config, target=None):
  """The Δ to hold: ``target`` (each element's, under contextual Δ) or the env's."""
  return env_config.target_decision_dt if target is None else target


def time_credit(env_config, totals, target=None) -> jax.Array:
  """Σ n·δ − k·Δ of ``totals`` (running ``decisions`` and ``seconds``, e.g. an episode's); Δ: the
  env's, or each element's ``target`` (contextual Δ)."""
  return totals.seconds - held_target(env_config, target) * totals.decisions


def budget_guard(env_config, action: jax.Array, credit: jax.Array, target=None) -> tuple[jax.Array, jax.Array]:
  """The budget guard: lengthens a decision just enough that the time credit Σ n·δ − k·Δ
  (``credit``, before this decision; ``time_credit`` of an episode's running totals) stays ≥ 0,
  so the mean decision time of what the credit covers is ≥ Δ. A decision the policy already
  makes long enough passes unchanged. ``target``: each element's Δ (default: the env's). Returns
  (action, lengthened)."""
  needed_sim_dt = (held_target(env_config, target) - credit) / env_config.frame_skip
  taken = env_config.sim_dt_from_action(env_config.time_action(action))
  lengthened = taken < needed_sim_dt
  return _lengthen(env_config, action, needed_sim_dt, lengthened), lengthened


def _lengthen(env_config, action: jax.Array, needed_sim_dt: jax.Array, lengthened: jax.Array) -> jax.Array:
  """``action`` with the time action of the ``lengthened`` decisions set to ``needed_sim_dt``
  (at most δ_max); the rest unchanged."""
  guarded = env_config.action_from_sim_dt(jnp.minimum(needed_sim_dt, env_config.sim_dt_max))
  u = jnp.where(lengthened, guarded.astype(action.dtype), env_config.time_action(action))
  return env_config.with_time_action(action, u)


def pooled_guard(env_config, action: jax.Array, credit: jax.Array,
                 sampling: np.ndarray, target=None) -> tuple[jax.Array, jax.Array]:
  """The pooled budget guard: ``credit`` (a scalar, Σ n·δ − k·Δ of the decisions the ``sampling``
  envs took since the chunk began, ≥ 0) stays ≥ 0 after this step's decisions. Where the step's
  own decisions would take it below 0, the shortest are raised to one common floor f, the lowest
  with g(f) = credit + Σ_i (max(n·δ_i, f) − Δ) ≥ 0. g is the maximum of the lines
  g_k(f) = credit − mΔ + k·f + (sum of all but the k shortest), k = 1..m (equal to it where the
  k shortest lie below f), so its root is the smallest root of the lines: one sort, no search.
  A step that keeps the credit ≥ 0 as it is passes unchanged. ``target``: each env's Δ
  (contextual Δ; mΔ becomes the sampling envs' Σ Δ_i), default the env's. Returns (action,
  lengthened)."""
  n = env_config.frame_skip
  taken = n * env_config.sim_dt_from_action(env_config.time_action(action)).astype(jnp.float32)
  m = int(np.sum(sampling))
  owed = m * env_config.target_decision_dt if target is None else jnp.sum(
      target[..., np.flatnonzero(sampling)], axis=-1, keepdims=True)
  shortest = jnp.sort(taken[..., np.flatnonzero(sampling)], axis=-1)  # (..., m), ascending
  total = jnp.sum(shortest, axis=-1, keepdims=True)
  rest = total - jnp.cumsum(shortest, axis=-1)  # sum of all but the k shortest, k = 1..m
  k = np.arange(1, m + 1, dtype=np.float32)
  floor = jnp.min((owed - credit[..., None] - rest) / k, axis=-1, keepdims=True)
  floor = jnp.where(credit[..., None] + total - owed >= 0, 0.0, floor)
  lengthened = sampling & (taken < floor)
  return _lengthen(env_config, action, floor / n, lengthened), lengthened


def deployed_action(config: TrainConfig, spec, mean: jax.Array, log_std: jax.Array, episode,
                    target=None):
  """The action the deployed policy takes (evaluation and ``deterministic_envs``): the time rule of
  ``deterministic_policy_action``, then, with λ on, the budget guard on the episode's running
  totals (towards each element's ``target`` Δ under contextual Δ). Returns (action, n·δ under
  each time rule, lengthened by the guard)."""
  env_config = spec.time
  action, rules = deterministic_policy_action(env_config, config.eval_time_action, mean, log_std, spec.dist)
  if spec.constrained:
    action, lengthened = budget_guard(env_config, action, time_credit(env_config, episode, target), target)
  else:
    lengthened = jnp.zeros(rules.shape[1:], bool)
  return action, rules, lengthened

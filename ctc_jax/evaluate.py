"""Deterministic evaluation, one full episode per evaluation env: torques tanh(mean); the time
action by ``TrainConfig.eval_time_action`` (the stochastic policy's expected δ, or tanh(mean)),
then, in the constrained mode, the budget guard (``TrainConfig.eval_budget_guard``)."""

from __future__ import annotations

import math
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ctc_jax import normalizer as obs_norm
from ctc_jax.config import TrainConfig
from ctc_jax.networks import deterministic_action, make_networks
from ctc_jax.sharding import Placement


_NODES, _WEIGHTS = np.polynomial.hermite.hermgauss(16)


def expected_sim_dt(env_config, mean: jax.Array, log_std: jax.Array) -> jax.Array:
  """E[δ(tanh(x))] for x ~ N(mean, exp(log_std)): Gauss-Hermite quadrature with 16 nodes."""
  x = mean[..., None] + math.sqrt(2.0) * jnp.exp(log_std)[..., None] * _NODES
  sim_dt = env_config.sim_dt_from_action(jnp.tanh(x))
  return jnp.sum(sim_dt * _WEIGHTS, axis=-1) / math.sqrt(math.pi)


def deterministic_policy_action(env_config, rule: str, mean: jax.Array, log_std: jax.Array):
  """The deployed action: tanh(mean) torques; the time action by ``rule`` (see
  ``TrainConfig.eval_time_action``). Returns (action, n·δ under each rule (expected, tanh_mean))."""
  action = deterministic_action(mean)
  if not env_config.learns_dt:
    return action, jnp.zeros((2, *action.shape[:-1]))
  n = env_config.frame_skip
  expected = expected_sim_dt(env_config, env_config.time_action(mean), env_config.time_action(log_std))
  rules = jnp.stack([n * expected, env_config.decision_dt(action)])
  if rule == "expected":
    action = env_config.with_time_action(action, env_config.action_from_sim_dt(expected))
  return action, rules


def time_credit(env_config, totals) -> jax.Array:
  """Σ n·δ − k·Δ of ``totals`` (running ``decisions`` and ``seconds``, e.g. an episode's)."""
  return totals.seconds - env_config.target_decision_dt * totals.decisions


def budget_guard(env_config, action: jax.Array, credit: jax.Array) -> tuple[jax.Array, jax.Array]:
  """The budget guard: lengthens a decision just enough that the time credit Σ n·δ − k·Δ
  (``credit``, before this decision; ``time_credit`` of an episode's running totals) stays ≥ 0,
  so the mean decision time of what the credit covers is ≥ Δ. A decision the policy already
  makes long enough passes unchanged. Returns (action, lengthened)."""
  needed_sim_dt = (env_config.target_decision_dt - credit) / env_config.frame_skip
  taken = env_config.sim_dt_from_action(env_config.time_action(action))
  lengthened = taken < needed_sim_dt
  guarded = env_config.action_from_sim_dt(jnp.minimum(needed_sim_dt, env_config.sim_dt_max))
  u = jnp.where(lengthened, guarded.astype(action.dtype), env_config.time_action(action))
  return env_config.with_time_action(action, u), lengthened


def training_guard(config: TrainConfig, env_config, action: jax.Array, episode, chunk_credit: jax.Array):
  """The guard on training decisions (``train_budget_guard``): the episode's credit, and with
  ``train_budget_per_chunk`` also the env's credit since the chunk began (``chunk_credit``), so
  both stay ≥ 0. Returns (action, lengthened)."""
  credit = time_credit(env_config, episode)
  if config.train_budget_per_chunk:
    credit = jnp.minimum(credit, chunk_credit)
  return budget_guard(env_config, action, credit)


def deployed_action(config: TrainConfig, env_config, mean: jax.Array, log_std: jax.Array, episode):
  """The action the deployed policy takes (evaluation and ``deterministic_envs``): the time rule of
  ``deterministic_policy_action``, then the budget guard where it is on (``eval_budget_guard``
  with λ on). Returns (action, n·δ under each time rule, lengthened by the guard)."""
  action, rules = deterministic_policy_action(env_config, config.eval_time_action, mean, log_std)
  if config.eval_budget_guard and config.lambda_on(env_config):
    action, lengthened = budget_guard(env_config, action, time_credit(env_config, episode))
  else:
    lengthened = jnp.zeros(rules.shape[1:], bool)
  return action, rules, lengthened


def evaluation_limit(config: TrainConfig, env_config) -> int:
  """Decisions after which every evaluation episode has ended: H over the shortest decision
  (+ 1), or, under the budget guard, H / Δ (+ 2 for rounding), since a guarded episode's mean
  decision time never falls below Δ. Ant's exact bound drops from 5 001 to 1 002 that way."""
  limit = env_config.max_decisions
  if config.eval_budget_guard and config.lambda_on(env_config):
    limit = min(limit, int(math.ceil(env_config.episode_seconds / env_config.target_decision_dt)) + 2)
  return limit


def deployed_policy(train_state) -> dict:
  """What the deterministic policy needs from a train state (and what experiments save):
  ``{"normalizer", "actor_params"}``."""
  return {"normalizer": train_state.normalizer, "actor_params": train_state.learner.actor_params}


def make_evaluate(config: TrainConfig, env, devices=None) -> Callable:
  """``evaluate(train_state, key) -> metrics``: means over ``config.eval_envs`` episodes of the
  return, decisions per episode, physical duration (s) and mean decision time (s), read from the
  env's own episode bookkeeping (the first episode each env finishes; later ones are ignored)."""
  evaluate_policy = make_evaluate_policy(config, env, devices)
  return lambda train_state, key: evaluate_policy(deployed_policy(train_state), key)


def make_evaluate_policy(config: TrainConfig, env, devices=None) -> Callable:
  """``evaluate(policy, key) -> metrics`` for ``policy = {"normalizer", "actor_params"}`` (what
  experiments/train_modes.py saves); see ``make_evaluate``."""
  steps = make_evaluation_steps(config, env, devices)
  return lambda policy, key: steps.finish(steps.advance(policy, steps.start(key), steps.limit))


class EvaluationSteps(NamedTuple):
  """One evaluation in pieces, so a host can run it in segments (progress, Ctrl-C between them):
  ``finish(advance(policy, start(key), limit))`` is the whole evaluation, and splitting ``limit``
  over several ``advance`` calls gives the same result. ``num_decisions`` may be a traced int32."""
  start: Callable  # key -> carry
  advance: Callable  # (policy, carry, num_decisions) -> carry
  finish: Callable  # carry -> metrics
  done: Callable  # carry -> bool: every episode finished (or the step bound reached)
  limit: int  # decisions after which every episode has ended (``evaluation_limit``)


def make_evaluation_steps(config: TrainConfig, env, devices=None) -> EvaluationSteps:
  placement = Placement(devices)
  config.validate(placement.num_devices)
  networks = make_networks(env.action_size, config.actor_hidden, config.critic_hidden)
  env_config = env.config
  limit = evaluation_limit(config, env_config)

  def act(policy, env_state):
    """``deployed_action`` at the elements' observations and running episodes."""
    obs = env_state.obs
    if config.normalize_observations:
      obs = obs_norm.normalize(policy["normalizer"], obs)
    mean, log_std = networks.actor_apply(policy["actor_params"], obs.astype(jnp.float32))
    return deployed_action(config, env_config, mean, log_std, env_state.episode)

  def start(key: jax.Array):
    env_state = placement.split(jax.vmap(env.reset)(jax.random.split(key, config.eval_envs)))
    finished = jnp.zeros((config.eval_envs,), bool)
    rule_sums = jnp.zeros((4,), jnp.float32)  # Σ n·δ of each time rule, states visited, guarded
    return jnp.zeros((), jnp.int32), env_state, finished, env_state.last_episode, rule_sums

  def done(carry):
    t, _, finished, _, _ = carry
    return (t >= limit) | jnp.all(finished)

  def advance(policy, carry, num_decisions):
    stop = jnp.minimum(carry[0] + jnp.asarray(num_decisions, jnp.int32), limit)

    def body(carry):
      t, env_state, finished, first, rule_sums = carry
      action, rules, lengthened = act(policy, env_state)
      rules = jnp.concatenate([rules, jnp.ones_like(rules[:1]), lengthened[None].astype(rules.dtype)])
      rule_sums = rule_sums + jnp.sum(jnp.where(finished, 0.0, rules), axis=-1)
      env_state = placement.split(jax.vmap(env.step)(env_state, action))
      newly = env_state.done & ~finished
      first = jax.tree.map(lambda new, old: jnp.where(newly, new, old), env_state.last_episode, first)
      return t + 1, env_state, finished | env_state.done, first, rule_sums

    return jax.lax.while_loop(lambda c: (c[0] < stop) & ~done(c), body, carry)

  def finish(carry):
    _, _, finished, first, rule_sums = carry
    decisions = jnp.maximum(jnp.sum(first.decisions), 1).astype(jnp.float32)
    states = jnp.maximum(rule_sums[2], 1.0)
    return {"eval_return": jnp.mean(first.ret), "eval_decisions": jnp.mean(first.decisions.astype(jnp.float32)),
            "eval_seconds": jnp.mean(first.seconds), "eval_decision_dt": jnp.mean(first.mean_decision_dt),
            # decision-weighted over the eval episodes, and what each time rule picks on those states
            "eval_pooled_decision_dt": jnp.sum(first.seconds) / decisions,
            "eval_rule_decision_dt_expected": rule_sums[0] / states,
            "eval_rule_decision_dt_tanh_mean": rule_sums[1] / states,
            # share of the deployed decisions the budget guard lengthened (0 when it is off)
            "eval_guard_share": rule_sums[3] / states,
            "eval_finished": jnp.mean(finished.astype(jnp.float32))}

  return EvaluationSteps(start=start, advance=advance, finish=finish, done=done, limit=limit)

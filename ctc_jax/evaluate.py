"""Deterministic evaluation, one full episode per evaluation env, acting with the deployed policy
(``make_policy``: tanh(mean) torques, the time rule, the budget guard in the constrained mode)."""

from __future__ import annotations

import math
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp

from ctc_jax.collect import batched_step
from ctc_jax.sac.config import TrainConfig
from ctc_jax.policy import deployed_policy, make_policy
from ctc_jax.sharding import Placement
from ctc_jax.spec import EnvSpec


def evaluation_limit(spec: EnvSpec) -> int:
  """Decisions after which every evaluation episode has ended: H over the shortest decision
  (+ 1), or, under the budget guard, H / Δ (+ 2 for rounding), since a guarded episode's mean
  decision time never falls below Δ. Ant's exact bound drops from 5 001 to 1 002 that way."""
  time = spec.time
  limit = time.max_decisions
  if spec.constrained:
    limit = min(limit, int(math.ceil(time.episode_seconds / time.target_decision_dt)) + 2)
  return limit


def make_evaluate(config: TrainConfig, env, devices=None) -> Callable:
  """``evaluate(train_state, key) -> metrics``: means over ``config.eval_envs`` episodes of the
  return, decisions per episode, physical duration (s) and mean decision time (s), read from the
  env's own episode bookkeeping (the first episode each env finishes; later ones are ignored)."""
  evaluate_policy = make_evaluate_policy(config, env, devices)
  return lambda train_state, key: evaluate_policy(deployed_policy(train_state), key)


def make_evaluate_policy(config: TrainConfig, env, devices=None) -> Callable:
  """``evaluate(policy, key) -> metrics`` for ``policy = {"normalizer", "actor_params"}`` (what
  experiments/paper/train_modes.py saves); see ``make_evaluate``."""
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
  spec = EnvSpec.of(config, env, placement)
  step = batched_step(env, spec.eval_env_chunk)
  limit = evaluation_limit(spec)
  deployed = make_policy(config, spec)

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
      action, info = deployed(policy, env_state.obs, env_state.episode)
      rules = info["rule_decision_dt"]
      rules = jnp.concatenate([rules, jnp.ones_like(rules[:1]), info["lengthened"][None].astype(rules.dtype)])
      rule_sums = rule_sums + jnp.sum(jnp.where(finished, 0.0, rules), axis=-1)
      env_state = placement.split(step(env_state, action))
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

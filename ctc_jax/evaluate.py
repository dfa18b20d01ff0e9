"""Deterministic evaluation, one full episode per evaluation env, acting with the deployed policy
(``make_policy``: tanh(mean) torques, the time rule, the budget guard in the constrained mode)."""

from __future__ import annotations

import math
from typing import Callable, NamedTuple, Optional

import jax
import jax.numpy as jnp
import numpy as np

from ctc_jax.collect import batched_step
from ctc_jax.sac.config import TrainConfig
from ctc_jax.policy import deployed_policy, make_policy
from ctc_jax.sharding import Placement
from ctc_jax.spec import EnvSpec


def evaluation_limit(spec: EnvSpec, target: Optional[float] = None) -> int:
  """Decisions after which every evaluation episode has ended: H over the shortest decision
  (+ 1), or, under the budget guard, H / Δ (+ 2 for rounding), since a guarded episode's mean
  decision time never falls below Δ (``target``: the shortest Δ held, default the env's). Ant's
  exact bound drops from 5 001 to 1 002 that way."""
  time = spec.time
  limit = time.max_decisions
  if spec.constrained:
    target = time.target_decision_dt if target is None else target
    limit = min(limit, int(math.ceil(time.episode_seconds / target)) + 2)
  return limit


def evaluation_targets(config: TrainConfig, spec: EnvSpec, target=None) -> Optional[np.ndarray]:
  """Each evaluation env's Δ under contextual Δ: ``target`` for all where given, else the range
  log-spaced over the envs (``Context.grid``); None without contextual Δ."""
  if spec.context is None:
    return None
  if target is not None:
    return np.full((config.eval_envs,), target, np.float32)
  return spec.context.grid(config.eval_envs)


def make_evaluate(config: TrainConfig, env, devices=None) -> Callable:
  """``evaluate(train_state, key) -> metrics``: means over ``config.eval_envs`` episodes of the
  return, decisions per episode, physical duration (s) and mean decision time (s), read from the
  env's own episode bookkeeping (the first episode each env finishes; later ones are ignored)."""
  evaluate_policy = make_evaluate_policy(config, env, devices)
  return lambda train_state, key: evaluate_policy(deployed_policy(train_state), key)


def make_sweep(config: TrainConfig, env, targets, devices=None) -> Callable:
  """``sweep(policy, key) -> metrics``, each with a leading axis over ``targets``: the evaluation
  of a policy trained under contextual Δ at each Δ of ``targets`` (inside the training range or
  beyond it), all in one program (one batch of ``len(targets)·eval_envs`` episodes)."""
  if config.dual.target_decision_dt_range is None:
    raise ValueError("a sweep over Δ needs a policy trained under contextual Δ (target_decision_dt_range)")
  targets = np.asarray(targets, np.float32)
  steps = make_evaluation_steps(config, env, devices, shortest_target=float(targets.min()))

  def sweep(policy, key):
    one = lambda target: steps.finish(steps.advance(policy, steps.start(key, target), steps.limit))
    return jax.vmap(one)(jnp.asarray(targets))
  return sweep


def make_evaluate_policy(config: TrainConfig, env, devices=None, target=None) -> Callable:
  """``evaluate(policy, key) -> metrics`` for ``policy = {"normalizer", "actor_params"}`` (what
  experiments/paper/train_modes.py saves); see ``make_evaluate``. ``target``: the Δ every episode
  holds, for a policy trained under contextual Δ (default: ``evaluation_targets``' grid)."""
  steps = make_evaluation_steps(config, env, devices, target)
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


def make_evaluation_steps(config: TrainConfig, env, devices=None, target=None,
                          shortest_target=None) -> EvaluationSteps:
  """``target``: contextual Δ's default for ``start`` (``evaluation_targets``); ``shortest_target``:
  the shortest Δ any ``start(key, target)`` will be given (the step bound; default the range's)."""
  placement = Placement(devices)
  config.validate(placement.num_devices)
  spec = EnvSpec.of(config, env, placement)
  step = batched_step(env, spec.eval_env_chunk)
  default_targets = evaluation_targets(config, spec, target)
  if shortest_target is None and default_targets is not None:
    shortest_target = float(np.min(default_targets))
  limit = evaluation_limit(spec, shortest_target)
  deployed = make_policy(config, spec)

  def start(key: jax.Array, target=None):
    """The carry of a fresh evaluation; ``target``: under contextual Δ, the Δ of every episode
    (may be traced; default ``evaluation_targets``')."""
    env_state = placement.split(jax.vmap(env.reset)(jax.random.split(key, config.eval_envs)))
    finished = jnp.zeros((config.eval_envs,), bool)
    rule_sums = jnp.zeros((4,), jnp.float32)  # Σ n·δ of each time rule, states visited, guarded
    targets = None
    if default_targets is not None:
      targets = jnp.asarray(default_targets) if target is None else jnp.full(
          (config.eval_envs,), target, jnp.float32)
    return jnp.zeros((), jnp.int32), env_state, finished, env_state.last_episode, rule_sums, targets

  def done(carry):
    t, _, finished = carry[:3]
    return (t >= limit) | jnp.all(finished)

  def advance(policy, carry, num_decisions):
    stop = jnp.minimum(carry[0] + jnp.asarray(num_decisions, jnp.int32), limit)

    def body(carry):
      t, env_state, finished, first, rule_sums, targets = carry
      action, info = deployed(policy, env_state.obs, env_state.episode, target=targets)
      rules = info["rule_decision_dt"]
      rules = jnp.concatenate([rules, jnp.ones_like(rules[:1]), info["lengthened"][None].astype(rules.dtype)])
      rule_sums = rule_sums + jnp.sum(jnp.where(finished, 0.0, rules), axis=-1)
      env_state = placement.split(step(env_state, action))
      newly = env_state.done & ~finished
      first = jax.tree.map(lambda new, old: jnp.where(newly, new, old), env_state.last_episode, first)
      return t + 1, env_state, finished | env_state.done, first, rule_sums, targets

    return jax.lax.while_loop(lambda c: (c[0] < stop) & ~done(c), body, carry)

  def finish(carry):
    _, _, finished, first, rule_sums, targets = carry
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
            "eval_finished": jnp.mean(finished.astype(jnp.float32)),
            **({} if targets is None else {  # each episode's mean decision time over its Δ
                "eval_decision_dt_ratio": jnp.mean(first.mean_decision_dt / targets)})}

  return EvaluationSteps(start=start, advance=advance, finish=finish, done=done, limit=limit)

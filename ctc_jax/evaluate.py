"""Deterministic evaluation: tanh of the policy mean, one full episode per evaluation env."""

from __future__ import annotations

import math
from typing import Callable

import jax
import jax.numpy as jnp

from ctc_jax import normalizer as obs_norm
from ctc_jax.config import TrainConfig
from ctc_jax.networks import deterministic_action, make_networks
from ctc_jax.sharding import Placement


def max_decisions(env_config) -> int:
  """Static bound on decisions per episode: ceil(H / shortest decision time)."""
  shortest = env_config.decision_dt_min if env_config.learns_dt else env_config.decision_dt_ori
  return int(math.ceil(env_config.episode_seconds / shortest)) + 1


def make_evaluate(config: TrainConfig, env, devices=None) -> Callable:
  """``evaluate(train_state, key) -> metrics``: means over ``config.eval_envs`` episodes of the
  return, decisions per episode, physical duration (s) and mean decision time (s), read from the
  env's own episode bookkeeping (the first episode each env finishes; later ones are ignored)."""
  placement = Placement(devices)
  config.validate(placement.num_devices)
  networks = make_networks(env.action_size, config.actor_hidden, config.critic_hidden)
  limit = max_decisions(env.config)

  def act(train_state, obs):
    if config.normalize_observations:
      obs = obs_norm.normalize(train_state.normalizer, obs)
    mean, _ = networks.actor_apply(train_state.learner.actor_params, obs.astype(jnp.float32))
    return deterministic_action(mean)

  def evaluate(train_state, key: jax.Array):
    env_state = placement.split(jax.vmap(env.reset)(jax.random.split(key, config.eval_envs)))
    finished = jnp.zeros((config.eval_envs,), bool)
    first = env_state.last_episode

    def cond(carry):
      t, _, finished, _ = carry
      return (t < limit) & ~jnp.all(finished)

    def body(carry):
      t, env_state, finished, first = carry
      env_state = placement.split(jax.vmap(env.step)(env_state, act(train_state, env_state.obs)))
      newly = env_state.done & ~finished
      first = jax.tree.map(lambda new, old: jnp.where(newly, new, old), env_state.last_episode, first)
      return t + 1, env_state, finished | env_state.done, first

    _, _, finished, first = jax.lax.while_loop(cond, body, (jnp.zeros((), jnp.int32), env_state,
                                                            finished, first))
    return {"eval_return": jnp.mean(first.ret), "eval_decisions": jnp.mean(first.decisions.astype(jnp.float32)),
            "eval_seconds": jnp.mean(first.seconds), "eval_decision_dt": jnp.mean(first.mean_decision_dt),
            "eval_finished": jnp.mean(finished.astype(jnp.float32))}

  return evaluate

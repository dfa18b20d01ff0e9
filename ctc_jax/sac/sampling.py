"""The batches a gradient step learns from: uniform draws from the replay as one-step or n-step
returns (``make_sampler``), the recent states that ``dual_estimator=recent`` measures
(``make_recent_penalty``), and a step's keys."""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp

from ctc_jax import replay
from ctc_jax.deployed import deterministic_policy_action
from ctc_jax.sac import returns
from ctc_jax.sac.config import TrainConfig
from ctc_jax.sac.networks import Networks
from ctc_jax.sac.terms import Terms
from ctc_jax.sharding import Placement


def make_sampler(config: TrainConfig, terms: Terms, placement: Placement) -> Callable:
  """``sample(buffer, key, num_batches) -> returns.Batch`` with leaves (num_batches, batch_size,
  ...): independent uniform draws from the replay, as one-step or ``n_step`` returns."""

  def sample(buffer, key, num_batches):
    draws = num_batches * config.sac.batch_size
    if config.sac.n_step == 1:
      batch = returns.one_step(replay.sample(buffer, key, draws, placement.num_devices), terms.discount)
    else:
      window, available = replay.sample_windows(buffer, key, draws, config.sac.n_step, placement.num_devices)
      # each decision's Δ: its own observation's under contextual Δ (one episode's: the same)
      penalty = lambda decision_dt: terms.decision_penalty(decision_dt, terms.target(window.obs))
      batch = returns.n_step(window, available, terms.discount, penalty)
    return replay.batches_of(batch, num_batches, config.sac.batch_size, placement.num_devices)

  return sample


def step_keys(key: jax.Array) -> jax.Array:
  """A gradient step's keys (next-state action, actor, ``recent``) from its key. Split four ways,
  the first unused, so that a seed draws the streams of the recorded runs."""
  return jax.random.split(key, 4)[1:]


def make_recent_penalty(config: TrainConfig, terms: Terms, networks: Networks,
                        placement: Placement) -> Callable:
  """``dual_estimator=recent``: ``(actor_params, normalizer, buffer, key) ->`` the mean penalty of
  the current policy on states of the last ``dual_window`` iterations, the smaller of the sampled
  δ's and the deployed rule's."""

  def recent_penalty(actor_params, normalizer, buffer, key) -> jax.Array:
    key_batch, key_policy = jax.random.split(key)
    batch = replay.sample_recent(buffer, key_batch, config.sac.batch_size, config.dual.dual_window,
                                 placement.num_devices)
    mean, log_std = networks.actor_apply(actor_params, terms.normalize(normalizer, batch.obs))
    sampled, _ = terms.spec.dist.sample(key_policy, mean, log_std)
    deployed, _ = deterministic_policy_action(terms.spec.time, config.eval_time_action, mean, log_std,
                                              terms.spec.dist)
    return jax.lax.stop_gradient(jnp.minimum(jnp.mean(terms.penalty(sampled)),
                                             jnp.mean(terms.penalty(deployed))))

  return recent_penalty

"""The policy as one function of the observation, the normaliser inside: ``make_policy``.

Training's sampling, evaluation, saved policies, figures and benchmarks all act through it, so the
deployed action (normalise, actor, tanh-mean torques, the time rule, the budget guard) is written
once. Its parameters are ``{"normalizer", "actor_params"}`` (``deployed_policy`` of a train state).
"""

from __future__ import annotations

from typing import Callable, Optional

import jax
import jax.numpy as jnp

from ctc_jax import normalizer as obs_norm
from ctc_jax.sac.config import TrainConfig
from ctc_jax.deployed import deployed_action
from ctc_jax.sac.networks import networks_of, sample_tanh_gaussian


def deployed_policy(train_state) -> dict:
  """The parameters ``make_policy``'s function takes, from a train state (what runs save)."""
  return {"normalizer": train_state.normalizer, "actor_params": train_state.learner.actor_params}


def make_policy(config: TrainConfig, env_config, action_size: int, deterministic: bool = True) -> Callable:
  """``policy(params, obs, episode=None, key=None) -> (action, info)`` for a batch of observations.

  ``deterministic``: the deployed action (``deployed_action``: tanh-mean torques, the time action by
  ``eval_time_action`` and, with λ on, the budget guard on ``episode``, the running totals of each
  element's episode); ``info`` = ``{"rule_decision_dt"``: n·δ under each time rule, ``"lengthened"``:
  where the guard acted``}``. Otherwise a reparameterised sample of the tanh-Gaussian from ``key``;
  ``info`` = ``{"log_prob"}``."""
  networks = networks_of(config, action_size)

  def distribution(params, obs):
    if config.normalize_observations:
      obs = obs_norm.normalize(params["normalizer"], obs)
    return networks.actor_apply(params["actor_params"], obs.astype(jnp.float32))

  def policy(params, obs: jax.Array, episode=None, key: Optional[jax.Array] = None):
    mean, log_std = distribution(params, obs)
    if deterministic:
      action, rules, lengthened = deployed_action(config, env_config, mean, log_std, episode)
      return action, {"rule_decision_dt": rules, "lengthened": lengthened}
    action, log_prob = sample_tanh_gaussian(key, mean, log_std)
    return action, {"log_prob": log_prob}

  return policy

"""The policy as one function of the observation, the normaliser inside: ``make_policy``.

Training's sampling, evaluation, saved policies, figures and benchmarks all act through it, so the
deployed action (normalise, actor, tanh-mean torques, the time rule, the budget guard) is written
once. Its parameters are ``{"normalizer", "actor_params"}`` (``deployed_policy`` of a train state).
"""

from __future__ import annotations

import dataclasses
from typing import Optional

import jax
import jax.numpy as jnp

from ctc_jax import normalizer as obs_norm
from ctc_jax.sac.config import TrainConfig
from ctc_jax.deployed import deployed_action
from ctc_jax.sac.networks import Networks, networks_of
from ctc_jax.spec import EnvSpec


def deployed_policy(train_state) -> dict:
  """The parameters ``make_policy``'s function takes, from a train state (what runs save)."""
  return {"normalizer": train_state.normalizer, "actor_params": train_state.learner.actor_params}


@dataclasses.dataclass(frozen=True)
class Policy:
  """``policy(params, obs, episode=None, key=None, target=None) -> (action, info)`` for a batch of
  observations: ``act`` on ``distribution``. Callers that take both actions at once (training's
  sampling and deterministic envs) compute the distribution once and call ``act`` of each.
  ``target``: the Δ (s) to hold, per element or one for all, for a policy trained under contextual
  Δ (``EnvSpec.context``; required there, unused elsewhere)."""
  config: TrainConfig
  spec: EnvSpec
  networks: Networks
  deterministic: bool

  def distribution(self, params, obs: jax.Array, target=None):
    """The actor's (mean, log_std) per action entry at the normalised observations (the policy's
    distribution: ctc_jax/sac/distributions.py)."""
    obs = obs_norm.network_input(params["normalizer"], self.spec.observe(obs, target),
                                 self.config.sac.normalize_observations)
    return self.networks.actor_apply(params["actor_params"], obs)

  def act(self, mean: jax.Array, log_std: jax.Array, episode=None, key: Optional[jax.Array] = None,
          target=None):
    """``deterministic``: the deployed action (``deployed_action``: tanh-mean torques, the time action
    by ``eval_time_action`` and, with λ on, the budget guard on ``episode``, the running totals of
    each element's episode); ``info`` = ``{"rule_decision_dt"``: n·δ under each time rule,
    ``"lengthened"``: where the guard acted``}``. Otherwise a reparameterised sample of the
    policy's distribution from ``key`` (ctc_jax/sac/distributions.py); ``info`` = ``{"log_prob"}``."""
    if self.deterministic:
      if self.spec.context is None:
        target = None  # the guard holds the env's Δ
      else:
        target = jnp.broadcast_to(jnp.asarray(target, jnp.float32), mean.shape[:-1])
      action, rules, lengthened = deployed_action(self.config, self.spec, mean, log_std, episode, target)
      return action, {"rule_decision_dt": rules, "lengthened": lengthened}
    action, log_prob = self.spec.dist.sample(key, mean, log_std)
    return action, {"log_prob": log_prob}

  def __call__(self, params, obs: jax.Array, episode=None, key: Optional[jax.Array] = None, target=None):
    return self.act(*self.distribution(params, obs, target), episode, key, target)


def make_policy(config: TrainConfig, spec: EnvSpec, deterministic: bool = True) -> Policy:
  """The deployed policy (``deterministic``) or the sampling one, for the env of ``spec``
  (``EnvSpec.of(config, env)``; see ``Policy``)."""
  return Policy(config, spec, networks_of(config.sac, spec.action_size), deterministic)

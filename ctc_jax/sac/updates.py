"""One gradient step of every trained quantity: twin critics (Eqs. 11-12), actor (Eq. 13),
entropy temperature, the dual λ (Eq. 14) and the Polyak average of the target critics.

``make_gradient_step`` composes the step from loss factories (``make_losses``, one pass per loss;
``make_joint_loss``, one pass for all) and the update each form runs; the loss arithmetic itself
is ``ctc_jax/sac/losses.py``, the λ update ``ctc_jax/sac/dual.py``, what the losses need from the env
and the mode ``ctc_jax/sac/terms.py`` and the replay batches ``ctc_jax/sac/sampling.py``.
"""

from __future__ import annotations

import dataclasses
from typing import Callable

import jax
import jax.numpy as jnp
import optax
from jax.flatten_util import ravel_pytree

from ctc_jax.sac import dual as dual_lib
from ctc_jax.sac import losses
from ctc_jax.sac.config import SACConfig, TrainConfig
from ctc_jax.sac.distributions import tanh_gaussian
from ctc_jax.sac.networks import Networks
from ctc_jax.sac.sampling import make_recent_penalty
from ctc_jax.sac.state import Learner
from ctc_jax.sac.terms import Terms
from ctc_jax.sharding import Placement


@dataclasses.dataclass(frozen=True)
class Optimisers:
  actor: optax.GradientTransformation
  critic: optax.GradientTransformation
  alpha: optax.GradientTransformation

  @classmethod
  def of(cls, config: SACConfig) -> "Optimisers":
    # on each network's parameters raveled into one vector: one fused kernel per optimiser
    adam = lambda lr: optax.adamw(lr, weight_decay=config.weight_decay) if config.weight_decay else optax.adam(lr)
    return cls(actor=optax.flatten(adam(config.actor_lr)), critic=optax.flatten(adam(config.critic_lr)),
               alpha=optax.adam(config.alpha_lr))


@dataclasses.dataclass(frozen=True)
class ParamLayout:
  """How the learner holds the networks' parameters: as the trees (``flat=False``, between
  iterations), or, inside the loop over the G steps, each network's (and the target critics')
  raveled into one vector, whose Adam step, update and Polyak average then fuse into one kernel
  per network. ``critic``/``actor`` give a tree from either form."""
  critic: Callable = lambda p: p
  actor: Callable = lambda p: p
  flat: bool = False

  @classmethod
  def flatten(cls, learner: Learner) -> tuple["ParamLayout", Learner]:
    """(layout, the same learner with its three parameter trees raveled)."""
    critic, unravel_critic = ravel_pytree(learner.critic_params)
    actor, unravel_actor = ravel_pytree(learner.actor_params)
    return cls(unravel_critic, unravel_actor, True), learner.replace(
        critic_params=critic, target_critic_params=ravel_pytree(learner.target_critic_params)[0],
        actor_params=actor)

  def trees(self, learner: Learner) -> Learner:
    """``learner`` with its parameters as trees (itself when they are)."""
    if not self.flat:
      return learner
    return learner.replace(critic_params=self.critic(learner.critic_params),
                           target_critic_params=self.critic(learner.target_critic_params),
                           actor_params=self.actor(learner.actor_params))


def gradient_update(loss_fn: Callable, optimiser: optax.GradientTransformation, params, opt_state,
                    *args):
  """(loss, aux, new params, new optimiser state) of one step on ``loss_fn(params, *args) ->
  (loss, aux)``."""
  (loss, aux), grads = jax.value_and_grad(loss_fn, has_aux=True)(params, *args)
  return (loss, aux, *optimiser_step(optimiser, params, opt_state, grads))


def optimiser_step(optimiser: optax.GradientTransformation, params, opt_state, grads):
  """(new params, new optimiser state) after one step on ``grads``."""
  updates, opt_state = optimiser.update(grads, opt_state, params)
  return optax.apply_updates(params, updates), opt_state


@dataclasses.dataclass(frozen=True)
class Losses:
  """Each loss as ``loss(params, ...) -> (loss, aux)``, the parameters it trains first."""
  critic: Callable
  """(critic_params, learner, batch, obs, next_obs, key): Eqs. 11-12."""
  actor: Callable
  """(actor_params, learner, batch, obs, key): Eq. 13; aux (log-probs, penalties) of the batch."""
  alpha: Callable
  """(log_alpha, log_prob): the entropy temperature."""


def make_losses(config: TrainConfig, terms: Terms, networks: Networks, target_entropy: float) -> Losses:
  """The three losses, each on its own pass (``update_passes=separate``)."""

  def policy(actor_params, obs, key):
    mean, log_std = networks.actor_apply(actor_params, obs)
    return terms.spec.dist.sample(key, mean, log_std)

  def critic_loss(critic_params, learner, batch, obs, next_obs, key):
    budget = terms.target(batch.obs)  # each sample's Δ under contextual Δ (its next state's too)
    alpha, lam = jnp.exp(learner.log_alpha), terms.lam(learner, budget)
    next_action, next_log_prob = policy(learner.actor_params, next_obs, key)
    next_q = networks.critic_q(learner.target_critic_params, next_obs, next_action).min(0)
    target = losses.critic_target(config.sac.reward_scale * batch.reward, batch.terminal, batch.discount,
                                  next_q, next_log_prob, terms.penalty(next_action, budget), alpha, lam,
                                  terms.entropy_weight(next_action), terms.window_penalty(batch))
    return networks.head.loss(networks.critic_apply(critic_params, obs, batch.action), target), ()

  def actor_loss(actor_params, learner, batch, obs, key):
    budget = terms.target(batch.obs)
    alpha, lam = jnp.exp(learner.log_alpha), terms.lam(learner, budget)
    action, log_prob = policy(actor_params, obs, key)
    q_min = networks.critic_q(learner.critic_params, obs, action).min(0)
    penalty = terms.penalty(action, budget)
    loss = losses.actor_loss(q_min, log_prob, penalty, alpha, lam, terms.entropy_weight(action))
    return loss, (log_prob, penalty)

  def alpha_loss(log_alpha, log_prob):
    return losses.temperature_loss(log_alpha, log_prob, target_entropy), ()

  return Losses(critic=critic_loss, actor=actor_loss, alpha=alpha_loss)


def make_joint_loss(config: TrainConfig, terms: Terms, networks: Networks,
                    target_entropy: float) -> Callable:
  """``joint(params, learner, batch, obs, next_obs, key_next, key_actor) -> (sum, aux)``, params
  (critics, actor, log α): Eqs. 11-13 and α's loss at the step's starting parameters, as one sum
  whose gradient in each of the three is that of its own loss (stop-gradients keep the rest out).
  The actor runs once on [obs; next_obs]; the critics, their frozen copies (for the actor's loss)
  and the targets run as one ensemble on their 3·n inputs, whose backward pass also forms the
  dropped gradients of the copies, the targets and the next-state rows."""
  sg = jax.lax.stop_gradient

  def joint_loss(params, learner, batch, obs, next_obs, key_next, key_actor):
    critic_params, actor_params, log_alpha = params
    budget = terms.target(batch.obs)  # each sample's Δ under contextual Δ
    alpha, lam, b = jnp.exp(sg(log_alpha)), terms.lam(learner, budget), obs.shape[0]
    mean, log_std = networks.actor_apply(actor_params, jnp.concatenate([obs, next_obs]))
    eps = jnp.concatenate([jax.random.normal(key_actor, mean[:b].shape, mean.dtype),
                           jax.random.normal(key_next, mean[b:].shape, mean.dtype)])
    if terms.spec.dist.time is None:
      action, log_prob = tanh_gaussian(eps, mean, log_std)
    else:  # the Beta time action draws from each half's own key
      halves = [terms.spec.dist.from_noise(eps[s], k, mean[s], log_std[s])
                for s, k in ((slice(None, b), key_actor), (slice(b, None), key_next))]
      action, log_prob = (jnp.concatenate(x) for x in zip(*halves))
    pi_action, pi_log_prob = action[:b], log_prob[:b]
    next_action, next_log_prob = sg(action[b:]), sg(log_prob[b:])
    stacked = jax.tree.map(lambda p, t: jnp.concatenate([p, sg(p), t]), critic_params,
                           learner.target_critic_params)
    n = networks.critic.num_critics
    inputs = [jnp.concatenate(pair, axis=-1) for pair in
              ((obs, batch.action), (obs, pi_action), (next_obs, next_action))]
    out = networks.ensemble_apply(stacked, jnp.concatenate([jnp.broadcast_to(x, (n,) + x.shape)
                                                            for x in inputs]))
    q = networks.head.q(out)
    target = losses.critic_target(config.sac.reward_scale * batch.reward, batch.terminal, batch.discount,
                                  q[2 * n:].min(0), next_log_prob, terms.penalty(next_action, budget), alpha,
                                  lam, terms.entropy_weight(next_action), terms.window_penalty(batch))
    c_loss = networks.head.loss(out[:n], target)
    penalty = terms.penalty(pi_action, budget)
    a_loss = losses.actor_loss(q[n:2 * n].min(0), pi_log_prob, penalty, alpha, lam,
                               terms.entropy_weight(pi_action))
    t_loss = losses.temperature_loss(log_alpha, pi_log_prob, target_entropy)
    return c_loss + a_loss + t_loss, (c_loss, a_loss, t_loss, pi_log_prob, penalty)

  return joint_loss


def make_separate_update(opt: Optimisers, loss: Losses) -> Callable:
  """``update(learner, batch, obs, next_obs, key_next, key_actor, layout) -> (learner, (losses…,
  log_prob, penalty))``: critics, actor and α, each from the step's starting parameters (as
  Brax's SAC), α on the actor's log-probs; one pass and gradient per loss. ``layout``: how
  ``learner`` holds its parameters (``ParamLayout``)."""

  def update(learner: Learner, batch, obs, next_obs, key_next, key_actor, layout: ParamLayout):
    c_loss, _, critic_params, critic_opt = gradient_update(
        lambda p, *args: loss.critic(layout.critic(p), *args), opt.critic, learner.critic_params,
        learner.critic_opt_state, layout.trees(learner), batch, obs, next_obs, key_next)
    updated = learner.replace(critic_params=critic_params, critic_opt_state=critic_opt)
    a_loss, (log_prob, penalty), actor_params, actor_opt = gradient_update(
        lambda p, *args: loss.actor(layout.actor(p), *args), opt.actor, learner.actor_params,
        learner.actor_opt_state, layout.trees(learner), batch, obs, key_actor)
    t_loss, _, log_alpha, alpha_opt = gradient_update(
        loss.alpha, opt.alpha, learner.log_alpha, learner.alpha_opt_state, log_prob)
    return updated.replace(actor_params=actor_params, actor_opt_state=actor_opt, log_alpha=log_alpha,
                           alpha_opt_state=alpha_opt), (c_loss, a_loss, t_loss, log_prob, penalty)

  return update


def make_batched_update(opt: Optimisers, joint_loss: Callable) -> Callable:
  """The same signature and update as ``make_separate_update``'s, from one gradient of
  ``joint_loss``."""

  def update(learner: Learner, batch, obs, next_obs, key_next, key_actor, layout: ParamLayout):
    params = (learner.critic_params, learner.actor_params, learner.log_alpha)

    def loss(params, *args):
      critic_params, actor_params, log_alpha = params
      return joint_loss((layout.critic(critic_params), layout.actor(actor_params), log_alpha), *args)
    (_, aux), grads = jax.value_and_grad(loss, has_aux=True)(params, layout.trees(learner), batch, obs,
                                                             next_obs, key_next, key_actor)
    critic_params, critic_opt = optimiser_step(opt.critic, learner.critic_params,
                                               learner.critic_opt_state, grads[0])
    actor_params, actor_opt = optimiser_step(opt.actor, learner.actor_params, learner.actor_opt_state,
                                             grads[1])
    log_alpha, alpha_opt = optimiser_step(opt.alpha, learner.log_alpha, learner.alpha_opt_state, grads[2])
    return learner.replace(critic_params=critic_params, critic_opt_state=critic_opt,
                           actor_params=actor_params, actor_opt_state=actor_opt,
                           log_alpha=log_alpha, alpha_opt_state=alpha_opt), aux

  return update


def delayed(updated: Learner, before: Learner, step_actor: jax.Array) -> Learner:
  """``updated`` with the actor's and α's parameters and optimiser states of ``before`` unless
  ``step_actor``: their update skipped (SBX's and TD3's policy delay)."""
  keep = lambda new, old: jax.tree.map(lambda a, b: jnp.where(step_actor, a, b), new, old)
  return updated.replace(
      actor_params=keep(updated.actor_params, before.actor_params),
      actor_opt_state=keep(updated.actor_opt_state, before.actor_opt_state),
      log_alpha=keep(updated.log_alpha, before.log_alpha),
      alpha_opt_state=keep(updated.alpha_opt_state, before.alpha_opt_state))


def make_gradient_step(config: TrainConfig, terms: Terms, networks: Networks, opt: Optimisers,
                       target_entropy: float, placement: Placement) -> Callable:
  """``step(learner, normalizer, batch, buffer, measured_decision_dt, keys, layout=ParamLayout())
  -> (learner, metrics)`` on one replay ``batch`` (``buffer`` serves ``recent``);
  ``measured_decision_dt`` feeds the dual unless ``dual_estimator`` samples π
  itself; ``keys``: the step's three, ``step_keys(key)`` (split before the loop over the G steps,
  which leaves the loop's body two kernels fewer, counted for an H100); ``layout``: how
  ``learner`` holds its parameters, trees or raveled (``ParamLayout``); ``index``: the gradient
  step's number in the run (int32), which ``policy_delay`` reads."""
  if config.impl.resolved_update_passes(placement.devices[0].platform) == "batched":
    update_networks = make_batched_update(opt, make_joint_loss(config, terms, networks, target_entropy))
  else:
    update_networks = make_separate_update(opt, make_losses(config, terms, networks, target_entropy))
  recent_penalty = make_recent_penalty(config, terms, networks, placement)

  def step(learner: Learner, normalizer, batch, buffer, measured_decision_dt, keys,
           layout: ParamLayout = ParamLayout(), index=None):
    key_next, key_actor, key_recent = keys
    batch = placement.split(batch)
    obs, next_obs = terms.normalize(normalizer, batch.obs), terms.normalize(normalizer, batch.next_obs)
    before = learner
    learner, (c_loss, a_loss, t_loss, log_prob, penalty) = update_networks(
        learner, batch, obs, next_obs, key_next, key_actor, layout)
    if config.sac.policy_delay > 1:  # the actor and α step only on every policy_delay-th gradient step
      learner = delayed(learner, before, index % config.sac.policy_delay == 0)
    measured = None
    if terms.spec.context is not None:  # per λ bin: its decisions' mean penalty, whether it had any
      mean_penalty, measured = measured_decision_dt
    elif config.dual.dual_estimator == "policy":
      mean_penalty = jnp.mean(penalty)
    elif config.dual.dual_estimator == "recent":
      mean_penalty = recent_penalty(layout.actor(learner.actor_params), normalizer, buffer, key_recent)
    else:
      mean_penalty = losses.time_penalty(measured_decision_dt, terms.spec.time.target_decision_dt)
    d_loss = jnp.zeros((), jnp.float32)
    if terms.constrained:  # static: λ stays put outside the constrained mode
      d_loss = dual_lib.loss(learner.dual.lam, mean_penalty)
      learner = learner.replace(dual=dual_lib.update(config.dual, learner.dual, mean_penalty, measured))
    learner = learner.replace(target_critic_params=optax.incremental_update(
        learner.critic_params, learner.target_critic_params, config.sac.tau))
    worst = mean_penalty
    if measured is not None:  # contextual Δ: the worst measured bin's (0 before any is measured)
      worst = jnp.where(jnp.any(measured), jnp.min(jnp.where(measured, mean_penalty, jnp.inf)), 0.0)
    metrics = {"critic_loss": c_loss, "actor_loss": a_loss, "alpha_loss": t_loss,
               "dual_loss": d_loss, "entropy": -jnp.mean(log_prob),
               "policy_penalty": jnp.mean(penalty), "dual_penalty": worst}
    return learner, metrics

  return step

"""Acting: one decision from every environment into the replay, and the per-episode and
on-policy decision-time bookkeeping that the dual and the logs read from it.

The last ``deterministic_envs`` environments act with the deployed policy; the rest sample. Every
statistic comes as a pair (sampling envs, deterministic envs), the first repeated when there are
no deterministic envs.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from ctc_jax import replay
from ctc_jax import normalizer as obs_norm
from ctc_jax.sac.config import TrainConfig
from ctc_jax.deployed import pooled_guard
from ctc_jax.policy import make_policy
from ctc_jax.sharding import Placement
from ctc_jax.spec import EnvSpec
from ctc_jax.sac.state import TrainState

EPISODE_SUMS = ("episodes", "episode_return_sum", "episode_decisions_sum", "episode_seconds_sum",
                "episode_decision_dt_sum")


def batched_step(env, chunk: int):
  """``jax.vmap(env.step)``, or for ``chunk`` > 0 the same over ``chunk`` envs at a time, one chunk
  after another (``ImplConfig.env_chunk``; ``chunk`` divides the batch)."""
  step = jax.vmap(env.step)
  if not chunk:
    return step

  def chunked(env_state, action):
    batch = action.shape[0]
    split = lambda x: x.reshape((batch // chunk, chunk) + x.shape[1:])
    out = jax.lax.map(lambda args: step(*args), jax.tree.map(split, (env_state, action)))
    return jax.tree.map(lambda x: x.reshape((batch,) + x.shape[2:]), out)
  return chunked


def transition(env_state, action, next_state, observe=lambda obs: obs) -> replay.Transition:
  """The replayed decision; ``observe``: what the networks see of an observation (under
  contextual Δ, with the episode's Δ appended: s' is still that episode's)."""
  return replay.Transition(
      obs=observe(env_state.obs).astype(jnp.float32), action=action.astype(jnp.float32),
      reward=next_state.reward.astype(jnp.float32),
      next_obs=observe(next_state.final_obs).astype(jnp.float32),
      terminal=next_state.terminal.astype(jnp.float32),
      decision_dt=next_state.decision_dt.astype(jnp.float32), done=next_state.done.astype(jnp.float32))


def episode_metrics(next_state, envs_mask) -> dict[str, jax.Array]:
  """Sums over the episodes of ``envs_mask`` that ended in this decision (env bookkeeping)."""
  done = (next_state.done & envs_mask).astype(jnp.float32)
  last = next_state.last_episode
  return dict(zip(EPISODE_SUMS, (jnp.sum(done), jnp.sum(done * last.ret), jnp.sum(done * last.decisions),
                                 jnp.sum(done * last.seconds), jnp.sum(done * last.mean_decision_dt))))


def episode_summary(sums, prefix: str = "") -> dict[str, jax.Array]:
  """Per-episode means over a chunk's finished episodes from summed ``episode_metrics`` (NaN if
  none finished)."""
  sums = {name: sums[prefix + name] for name in EPISODE_SUMS}
  episodes = sums["episodes"]
  ratio = lambda a, b: jnp.where(episodes > 0, a / jnp.maximum(b, 1.0), jnp.nan)
  out = {name[:-4]: ratio(sums[name], episodes) for name in sums if name.endswith("_sum")}
  # episode_decision_dt is Eq. 7's per-episode ratio; the pooled one is Σ seconds / Σ decisions
  # over the finished episodes, decision-weighted like the dual's input.
  out["episode_pooled_decision_dt"] = ratio(sums["episode_seconds_sum"], sums["episode_decisions_sum"])
  out["episodes"] = episodes
  return {prefix + k: v for k, v in out.items()}


class Collector:
  """The static pieces of acting; ``collect`` and ``pooled_decision_dt`` are pure."""

  def __init__(self, config: TrainConfig, env, spec: EnvSpec, placement: Placement, train_guard: bool):
    self.config, self.env, self.env_config, self.spec = config, env, spec.time, spec
    self.placement, self.train_guard = placement, train_guard
    self.sampled = make_policy(config, spec, deterministic=False)
    self.deployed = make_policy(config, spec)
    # static: which envs act with the deployed policy (the last ``deterministic_envs``)
    self.deterministic = np.arange(config.num_envs) >= config.num_envs - config.deterministic_envs
    # jitted (XLA inlines it): the iteration is traced twice, for the loop's zero sums and for
    # its body, and the second trace of the physics, the slowest to trace, is then a cache hit
    self.step = jax.jit(batched_step(env, spec.env_chunk))

  def place_buffer(self, buffer: replay.BufferState) -> replay.BufferState:
    return buffer.replace(data=self.placement.split(buffer.data, axis=1),
                          ptr=self.placement.split(buffer.ptr), count=self.placement.split(buffer.count))

  def collect(self, ts: TrainState, key: jax.Array, chunk_length=None):
    """One decision from every environment; inserts the finite transitions (nonfinite masked).
    ``chunk_length``: the iterations of a chunk, where a per-chunk guard's credit starts again
    (default ``iterations_per_chunk``; a traced int32 keeps the program the same for any length)."""
    cfg, env_config, context = self.config, self.env_config, self.spec.context
    key_policy, key_random = jax.random.split(key)
    obs, target = ts.env_state.obs, ts.target_dt
    observe = lambda o: self.spec.observe(o, target)
    normalizer = obs_norm.update(ts.normalizer, observe(obs)) if cfg.sac.normalize_observations else ts.normalizer
    params = {"normalizer": normalizer, "actor_params": ts.learner.actor_params}
    mean, log_std = self.sampled.distribution(params, obs, target)  # one actor pass for both groups of envs
    policy_action, _ = self.sampled.act(mean, log_std, key=key_policy)
    if cfg.deterministic_envs:
      deployed, _ = self.deployed.act(mean, log_std, ts.env_state.episode, target=target)
      policy_action = jnp.where(self.deterministic[:, None], deployed, policy_action)
    random_action = env_config.random_action(key_random, policy_action.shape)
    action = jnp.where(ts.env_steps < cfg.sac.learning_starts, random_action, policy_action)
    # the dual sees the behaviour policy's own δ, before the training guard lengthens any
    intended_dt = env_config.decision_dt(action)
    lengthened = jnp.zeros(intended_dt.shape, bool)
    chunk_credit = ts.chunk_credit
    per_chunk = cfg.guard.train_budget_guard == "chunk_pooled"
    if per_chunk:
      length = cfg.iterations_per_chunk if chunk_length is None else chunk_length
      chunk_credit = jnp.where(ts.iteration % length == 0, 0.0, chunk_credit)
    if self.train_guard:
      action, lengthened = pooled_guard(env_config, action, chunk_credit[0], ~self.deterministic,
                                        None if context is None else target)
    action = self.placement.split(action)
    next_state = self.placement.split(self.step(ts.env_state, action))
    buffer = self.place_buffer(replay.insert(
        ts.buffer, transition(ts.env_state, action, next_state, observe), valid=~next_state.nonfinite))
    sampled = episode_metrics(next_state, ~self.deterministic)
    decision_dt = self._group_means(next_state.decision_dt)
    dual_dt = self._group_means(jnp.where(self.deterministic, next_state.decision_dt, intended_dt))
    if per_chunk:
      spent = next_state.decision_dt.astype(jnp.float32) - (
          env_config.target_decision_dt if context is None else target)
      # one credit for the sampling envs, kept in every env's slot
      chunk_credit += jnp.sum(jnp.where(self.deterministic, 0.0, spent))
    bin_window, next_target, context_metrics = ts.bin_window, target, {}
    if context is not None:  # each λ bin's decisions, and a fresh Δ for each episode that ended
      ratio = intended_dt.astype(jnp.float32) / target
      bin_window = bin_window.at[ts.dt_window_count % cfg.dual.dual_window].set(
          context.bin_sums(ratio, target, ~self.deterministic))
      drawn = self.placement.split(context.draw(jax.random.fold_in(key, 1), target.shape))
      next_target = jnp.where(next_state.done, drawn, target)
      context_metrics = {"decision_dt_ratio": self._group_means(next_state.decision_dt / target)[0],
                         "policy_decision_dt_ratio": self._group_means(ratio)[0]}
    ts = ts.replace(normalizer=normalizer, buffer=buffer, env_state=next_state,
                    env_steps=ts.env_steps + cfg.num_envs,
                    sim_seconds=ts.sim_seconds + jnp.sum(next_state.decision_dt).astype(jnp.float32),
                    episode_decision_dt=self._update_episode_ema(ts.episode_decision_dt, sampled),
                    dt_window=ts.dt_window.at[ts.dt_window_count % cfg.dual.dual_window].set(dual_dt),
                    dt_window_count=ts.dt_window_count + 1,
                    chunk_credit=chunk_credit, target_dt=next_target, bin_window=bin_window)
    metrics = {**context_metrics, "reward": self._group_means(next_state.reward)[0], "decision_dt": decision_dt[0],
               "deterministic_decision_dt": decision_dt[1], "policy_decision_dt": dual_dt[0],
               "train_guard_share": self._group_means(lengthened)[0], **sampled}
    if cfg.deterministic_envs:
      deployed = episode_metrics(next_state, self.deterministic)
      metrics.update({f"deterministic_{k}": v for k, v in deployed.items()})
    return ts, metrics

  def _group_means(self, x: jax.Array) -> jax.Array:
    """(mean over the sampling envs, mean over the deterministic ones; the first if there are none)."""
    x = x.astype(jnp.float32)
    sampling = jnp.sum(jnp.where(self.deterministic, 0.0, x)) / float(np.sum(~self.deterministic))
    if not self.config.deterministic_envs:
      return jnp.stack([sampling, sampling])
    deployed = jnp.sum(jnp.where(self.deterministic, x, 0.0)) / float(self.config.deterministic_envs)
    return jnp.stack([sampling, deployed])

  def pooled_decision_dt(self, ts: TrainState) -> jax.Array:
    """Mean decision time (sampling envs, deterministic envs) of the decisions taken in the last
    ``dual_window`` iterations (each iteration has the same number of decisions per group, so
    this is the decision-weighted mean)."""
    sums, filled = self._window_sum(ts, ts.dt_window)
    return sums / jnp.maximum(filled, 1).astype(jnp.float32)

  def bin_penalty(self, ts: TrainState) -> tuple[jax.Array, jax.Array]:
    """Contextual Δ: (each λ bin's mean n·δ/Δ − 1 over the sampling envs' decisions of the last
    ``dual_window`` iterations, whether the bin had any)."""
    sums, _ = self._window_sum(ts, ts.bin_window)
    return sums[:, 0] / jnp.maximum(sums[:, 1], 1.0) - 1.0, sums[:, 1] > 0

  def _window_sum(self, ts: TrainState, window: jax.Array):
    """(the sum over the rows of ``window`` written so far, its ring of the last ``dual_window``
    iterations; how many rows that is)."""
    filled = jnp.minimum(ts.dt_window_count, self.config.dual.dual_window)
    valid = (jnp.arange(self.config.dual.dual_window) < filled).reshape((-1,) + (1,) * (window.ndim - 1))
    return jnp.sum(jnp.where(valid, window, 0.0), axis=0), filled

  def _update_episode_ema(self, ema, sums):
    n = sums["episodes"]
    batch_mean = sums["episode_decision_dt_sum"] / jnp.maximum(n, 1.0)
    rate = self.config.dual.episode_ema_rate
    return jnp.where(n > 0, (1.0 - rate) * ema + rate * batch_mean, ema).astype(jnp.float32)

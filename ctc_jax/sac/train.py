"""``make_train(config, env) -> (init, train_chunk, train)``: the whole SAC loop in one graph.

One iteration = one decision from every environment, insertion into the on-device replay, then G
gradient steps (critics, actor, temperature, dual, Polyak). All three functions are pure (keys live
in the state): ``jax.jit(jax.vmap(train))(keys)`` trains seeds at once, a restored state resumes
bit-for-bit. What the dual measures and why: ``DualConfig.dual_estimator`` and docs/paper.md.
"""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp

from ctc_jax import replay
from ctc_jax.sac import dual as dual_lib
from ctc_jax import normalizer as obs_norm
from ctc_jax.collect import Collector, episode_summary, transition
from ctc_jax.sac.config import TrainConfig
from ctc_jax.sac.networks import Networks, networks_of
from ctc_jax.sharding import Placement
from ctc_jax.sac.state import Learner, TrainState
from ctc_jax.sac.sampling import make_sampler, step_keys
from ctc_jax.sac.terms import Terms
from ctc_jax.spec import EnvSpec
from ctc_jax.sac.updates import Optimisers, ParamLayout, make_gradient_step

__all__ = ["Learner", "TrainState", "make_train", "make_update"]


def _f32(x) -> jax.Array:
  return jnp.asarray(x, jnp.float32)


class _Trainer:
  """Holds the static pieces (env, networks, optimisers, placement); its methods are pure."""

  def __init__(self, config: TrainConfig, env, placement: Placement | None = None):
    self.placement = placement or Placement()
    self.config = config.validate(self.placement.num_devices)
    if config.iterations < 1:
      raise ValueError(f"total_env_steps={config.total_env_steps} is less than one iteration "
                       f"(num_envs={config.num_envs} decisions)")
    self.env = env
    self.spec = EnvSpec.of(self.config, env, self.placement)
    self.constrained = self.spec.constrained
    self.networks: Networks = networks_of(config.sac, env.action_size)
    self.opt = Optimisers.of(config.sac)
    self.terms = Terms(self.config, self.spec)
    self.target_entropy = self.spec.target_entropy
    self.gradient_step = make_gradient_step(self.config, self.terms, self.networks, self.opt,
                                            self.target_entropy, self.placement)
    self.sample = make_sampler(self.config, self.terms, self.placement)
    self.collector = Collector(self.config, env, self.spec, self.placement,
                               train_guard=config.guard.train_budget_guard != "off" and self.constrained)

  # -- init -------------------------------------------------------------------------------------

  def init(self, key: jax.Array) -> TrainState:
    cfg = self.config
    key_net, key_env, key_loop = jax.random.split(key, 3)
    actor_params, critic_params = self.networks.init(key_net, self.spec.observation_size,
                                                     self.spec.action_size)
    log_alpha = _f32(jnp.log(cfg.sac.init_alpha))
    learner = Learner(
        actor_params=actor_params, critic_params=critic_params, target_critic_params=critic_params,
        actor_opt_state=self.opt.actor.init(actor_params),
        critic_opt_state=self.opt.critic.init(critic_params),
        alpha_opt_state=self.opt.alpha.init(log_alpha), log_alpha=log_alpha,
        dual=dual_lib.init(cfg.dual))
    env_state = jax.vmap(self.env.reset)(jax.random.split(key_env, cfg.num_envs))
    # Strip weak types an env's reset may leave, so init's state and a chunk's output state have
    # the same types and train_chunk compiles once.
    env_state = self.placement.split(jax.tree.map(lambda x: jnp.array(x, dtype=x.dtype), env_state))
    context = self.spec.context
    if context is None:
      target_dt = jnp.full((cfg.num_envs,), self.spec.time.target_decision_dt, jnp.float32)
      bin_window = jnp.zeros((0,), jnp.float32)
    else:  # each env's first episode draws its Δ (a stream of its own: the others are as without)
      target_dt = context.draw(jax.random.fold_in(key_env, 1), (cfg.num_envs,))
      bin_window = jnp.zeros((cfg.dual.dual_window, context.bins, 2), jnp.float32)
    target_dt = self.placement.split(target_dt)
    example = transition(env_state, jnp.zeros((cfg.num_envs, self.env.action_size)), env_state,
                         lambda obs: self.spec.observe(obs, target_dt))
    buffer = self.collector.place_buffer(replay.init(cfg.buffer_slots, example))
    zero_i = jnp.zeros((), jnp.int32)
    ts = TrainState(
        learner=learner, normalizer=obs_norm.init(self.spec.observation_size), buffer=buffer,
        env_state=env_state, key=key_loop, iteration=zero_i, env_steps=zero_i, grad_steps=zero_i,
        sim_seconds=_f32(0.0), episode_decision_dt=_f32(self.spec.time.decision_dt_ori),
        dt_window=jnp.zeros((cfg.dual.dual_window, 2), jnp.float32), dt_window_count=zero_i,
        chunk_credit=self.placement.split(jnp.zeros((cfg.num_envs,), jnp.float32)), chunk_sums={},
        target_dt=target_dt, bin_window=bin_window)
    return ts.replace(chunk_sums=self._zero_sums(ts))

  # -- learning ---------------------------------------------------------------------------------

  def measured_decision_dt(self, ts: TrainState) -> jax.Array:
    """The mean decision time an on-policy dual estimator sees (unused by ``policy``); under
    contextual Δ, each λ bin's (mean penalty, measured) (``Collector.bin_penalty``)."""
    if self.spec.context is not None:
      return self.collector.bin_penalty(ts)
    if self.config.dual.dual_estimator == "collected":
      return jnp.min(self.collector.pooled_decision_dt(ts))  # the budget holds for both groups
    return ts.episode_decision_dt

  def update(self, ts: TrainState, key: jax.Array, learn=None):
    """G gradient steps, or none during the prefill phase (until ``learning_starts`` env steps
    are in). ``learn`` None reads the phase from the state (a batched predicate under ``vmap``,
    where both branches then run); an unbatched bool says it, and only one branch runs."""
    measured_decision_dt = self.measured_decision_dt(ts)
    cfg = self.config

    def run(learner):
      layout, learner = ParamLayout.flatten(learner)  # the G steps carry each network's as one vector
      key_batches, step_key = jax.random.split(key)  # all G batches in one gather, as Brax's SAC
      batches = self.sample(ts.buffer, key_batches, cfg.sac.updates_per_step)
      keys = jax.vmap(step_keys)(jax.random.split(step_key, cfg.sac.updates_per_step))
      indices = ts.grad_steps + jnp.arange(cfg.sac.updates_per_step, dtype=jnp.int32)

      names = []

      def body(learner, inputs):
        key_step, batch, index = inputs
        learner, metrics = self.gradient_step(learner, ts.normalizer, batch, ts.buffer,
                                              measured_decision_dt, key_step, layout, index)
        names[:] = metrics  # the step's scalars stacked into one row: one write per step
        return learner, jnp.stack([metrics[name] for name in names])
      learner, rows = jax.lax.scan(body, learner, (keys, batches, indices), unroll=cfg.impl.learner_unroll)
      return layout.trees(learner), dict(zip(names, jnp.mean(rows, axis=0)))

    def skip(learner):
      shapes = jax.eval_shape(run, learner)[1]
      return learner, jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), shapes)

    ready = ts.env_steps >= self.config.sac.learning_starts if learn is None else jnp.asarray(learn)
    learner, metrics = jax.lax.cond(ready, run, skip, ts.learner)
    steps = jnp.where(ready, self.config.sac.updates_per_step, 0).astype(jnp.int32)
    return ts.replace(learner=learner, grad_steps=ts.grad_steps + steps), metrics

  # -- loops ------------------------------------------------------------------------------------

  def iteration(self, ts: TrainState, learn=None, chunk_length=None):
    key, key_collect, key_update = jax.random.split(ts.key, 3)
    ts, collect_metrics = self.collector.collect(ts.replace(key=key), key_collect, chunk_length)
    ts, update_metrics = self.update(ts, key_update, learn)
    pooled = self.collector.pooled_decision_dt(ts)
    return ts.replace(iteration=ts.iteration + 1), {
        **collect_metrics, **update_metrics, "pooled_decision_dt": pooled[0],
        "pooled_deterministic_decision_dt": pooled[1]}

  def _zero_sums(self, ts: TrainState):
    shapes = jax.eval_shape(self.iteration, ts)[1]
    return jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), shapes)

  def _iterations(self, ts: TrainState, count, first_iteration=None, chunk_length=None):
    """``count`` iterations (a traced int32 is fine), adding their metrics to the state's
    ``chunk_sums``, which start again at each chunk's first iteration: so the sums, added in one
    order, are the same however the chunk is split into calls. ``first_iteration``: the index of
    the first of them, known to the caller and unbatched under ``vmap`` (None: read from the
    state, batched)."""
    length = self.config.iterations_per_chunk if chunk_length is None else chunk_length

    def body(carry):
      i, ts = carry
      learn = None if first_iteration is None else first_iteration + i >= self.config.prefill_iterations
      fresh = ts.iteration % length == 0
      sums = jax.tree.map(lambda x: jnp.where(fresh, jnp.zeros_like(x), x), ts.chunk_sums)
      ts, metrics = self.iteration(ts, learn, chunk_length)
      return i + 1, ts.replace(chunk_sums=jax.tree.map(jnp.add, sums, metrics))

    count = jnp.asarray(count, jnp.int32)
    _, ts = jax.lax.while_loop(lambda c: c[0] < count, body, (jnp.zeros((), jnp.int32), ts))
    return ts, ((ts.iteration - 1) % length + 1).astype(jnp.float32)

  def train_chunk(self, ts: TrainState, num_iterations=None, first_iteration=None, chunk_length=None):
    """``num_iterations`` iterations (default ``iterations_per_chunk``); returns the state and the
    chunk's metrics. ``num_iterations`` may be a traced int32 (a jit argument): the host then picks
    each chunk's length without recompiling. ``first_iteration`` (= ``state.iteration``, passed
    by a host that knows it; unbatched under ``vmap(train_chunk, in_axes=(0, None, None))``)
    decides prefill per iteration without reading the batched state, so during prefill no
    gradient step is computed and thrown away. The iterations, hence the trained state, do not
    depend on where chunks end or on whether ``first_iteration`` is given. ``chunk_length``
    (default ``iterations_per_chunk``; unbatched like ``first_iteration``) is where a per-chunk
    guard's credit starts again: given as a traced int32, one compiled program serves every chunk
    length, so a resume with another ``--iterations-per-chunk`` finds it in the compilation cache."""
    count = self.config.iterations_per_chunk if num_iterations is None else num_iterations
    ts, done = self._iterations(ts, count, first_iteration, chunk_length)
    return ts, self._chunk_metrics(ts, ts.chunk_sums, done)

  def _chunk_metrics(self, ts: TrainState, sums, iterations) -> dict[str, jax.Array]:
    """Means over the chunk's ``iterations`` so far from the per-iteration ``sums``; finished-episode
    stats are per episode (NaN if none finished). A chunk run in several calls: the last call's
    are the chunk's, exactly."""
    metrics = {name: sums[name] / iterations for name in
               ("reward", "decision_dt", "policy_decision_dt", "train_guard_share",
                "pooled_decision_dt", "deterministic_decision_dt",
                "pooled_deterministic_decision_dt", "critic_loss", "actor_loss", "alpha_loss",
                "dual_loss", "entropy", "policy_penalty", "dual_penalty")}
    if self.spec.context is not None:
      metrics.update({name: sums[name] / iterations for name in ("decision_dt_ratio", "policy_decision_dt_ratio")})
      metrics["lam_max"] = jnp.max(ts.learner.dual.lam)
    metrics.update(episode_summary(sums))
    if self.config.deterministic_envs:
      metrics.update(episode_summary(sums, "deterministic_"))
    metrics.update(
        episode_decision_dt_ema=ts.episode_decision_dt,
        alpha=jnp.exp(ts.learner.log_alpha), lam=jnp.mean(self.terms.lam(ts.learner)),
        blowups=jnp.sum(ts.env_state.blowups), env_steps=ts.env_steps, grad_steps=ts.grad_steps,
        sim_seconds=ts.sim_seconds)
    return metrics

  def train(self, key: jax.Array):
    """The whole budget: ``num_chunks`` chunks (the last may be shorter); metrics stacked over
    chunks. The prefill phase is known from the (unbatched) chunk index, so under ``vmap`` no
    gradient step runs during it."""
    ipc, total = self.config.iterations_per_chunk, self.config.iterations
    return jax.lax.scan(
        lambda ts, index: self.train_chunk(ts, jnp.minimum(ipc, total - index * ipc), index * ipc),
        self.init(key), jnp.arange(self.config.num_chunks, dtype=jnp.int32))


def make_train(config: TrainConfig, env, devices=None) -> tuple[Callable, Callable, Callable]:
  """(init, train_chunk, train) for ``env`` (its ``config.mode`` picks mdp / ctc / constrained;
  ``DualConfig.constrained`` can turn λ on or off whatever the mode).

  ``init(key) -> TrainState``; ``train_chunk(state, num_iterations=None, first_iteration=None,
  chunk_length=None) -> (state, metrics)``;
  ``train(key) -> (state, metrics stacked over chunks)``. All pure and unjitted: wrap them in
  ``jax.jit`` (and ``jax.vmap`` over keys for several seeds). With more than one device visible
  (or ``devices`` given), the env batch, replay columns and gradient batches are split over them;
  sizes that do not divide raise ValueError here, before anything compiles.
  """
  trainer = _Trainer(config, env, Placement(devices))
  return trainer.init, trainer.train_chunk, trainer.train


def make_update(config: TrainConfig, env, devices=None) -> tuple[Callable, Callable]:
  """The learner alone, for benchmarks and profiles: ``(init, update)`` with ``init`` as in
  ``make_train`` and ``update(state, key) -> (state, metrics)`` running the G gradient steps of
  one iteration on whatever the state's replay holds (no collection, no prefill phase)."""
  trainer = _Trainer(config, env, Placement(devices))
  return trainer.init, lambda ts, key: trainer.update(ts, key, learn=True)

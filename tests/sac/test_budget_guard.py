"""The deployed policy's budget guard: every guarded episode's mean decision time is >= Δ."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ctc_jax import TrainConfig, make_evaluate, make_train
from ctc_jax.deployed import budget_guard, pooled_guard, time_credit
from ctc_jax.evaluate import make_evaluation_steps
from envs.config import EnvConfig
from envs.probe import PROBE_CONFIG, TrackingProbe
from envs.state import EpisodeStats

TINY = TrainConfig.of(num_envs=4, total_env_steps=4 * 20 * 2, iterations_per_chunk=20, batch_size=16,
                      updates_per_step=2, buffer_size=400, learning_starts=40, actor_hidden=(16, 16),
                      critic_hidden=(16, 16), eval_envs=4)


@pytest.mark.parametrize("time_map", ["log", "linear"])
def test_guarded_running_mean_never_falls_below_target(time_map):
  cfg = EnvConfig(mode="constrained", time_map=time_map, **PROBE_CONFIG).validate()
  target = cfg.target_decision_dt
  # A policy that mostly wants decisions shorter than Δ, with some long ones.
  u = jax.random.uniform(jax.random.PRNGKey(0), (300, 1), minval=-1.0, maxval=0.3)
  raw, guarded = EpisodeStats.zeros(), EpisodeStats.zeros()
  lengthened_count, raw_means, guarded_means = 0, [], []
  for k in range(u.shape[0]):
    action = jnp.concatenate([jnp.zeros((1,)), u[k]])
    out, lengthened = budget_guard(cfg, action, time_credit(cfg, guarded))
    before = float(guarded.seconds - target * guarded.decisions)
    needed = (target - before) / cfg.frame_skip
    if float(cfg.sim_dt_from_action(action[-1])) >= needed:  # long enough: passes unchanged
      assert not bool(lengthened) and float(out[-1]) == float(action[-1])
    assert float(out[0]) == 0.0  # torques untouched
    lengthened_count += int(lengthened)
    guarded = guarded.advance(cfg.decision_dt(out[None])[0], 0.0)
    raw = raw.advance(cfg.decision_dt(action[None])[0], 0.0)
    guarded_means.append(float(guarded.mean_decision_dt))
    raw_means.append(float(raw.mean_decision_dt))
  assert min(guarded_means) >= target * (1 - 1e-5)
  assert raw_means[-1] < 0.8 * target  # without the guard this policy breaks the budget
  assert 0 < lengthened_count < u.shape[0]  # the guard acts, and not on every decision
  assert guarded_means[-1] < 1.1 * target  # and lengthens no more than the budget needs


def _edit_output_layer(state, edit):
  """``state`` with ``edit(layer)`` applied to (a copy of) the actor's output layer's params."""
  params = jax.tree_util.tree_map(lambda x: x, state.learner.actor_params)
  mlp = params["params"]["MLP_0"]
  edit(mlp[sorted(mlp, key=lambda name: int(name.split("_")[-1]))[-1]])
  return state.replace(learner=state.learner.replace(actor_params=params))


def _short_sighted(state, env):
  """The initial actor with its time mean pushed to the shortest δ."""
  def edit(layer):
    layer["bias"] = layer["bias"].at[env.action_size - 1].set(-8.0)
  return _edit_output_layer(state, edit)


def test_evaluation_under_the_guard_keeps_the_budget_and_without_lambda_it_does_not():
  env = TrackingProbe("constrained")
  init, _, _ = make_train(TINY, env)
  state = _short_sighted(init(jax.random.PRNGKey(4)), env)
  target = env.config.target_decision_dt
  guarded = jax.jit(make_evaluate(TINY, env))(state, jax.random.PRNGKey(5))
  assert float(guarded["eval_decision_dt"]) >= target * (1 - 1e-5)
  assert float(guarded["eval_pooled_decision_dt"]) >= target * (1 - 1e-5)
  assert float(guarded["eval_guard_share"]) > 0.5
  # every guarded episode ends within the evaluation's bound H/Δ + 2, far below H/δ_min + 1
  limit = make_evaluation_steps(TINY, env).limit
  assert float(guarded["eval_finished"]) == 1.0 and float(guarded["eval_decisions"]) <= limit
  assert limit < env.config.max_decisions // 4
  # with λ off there is no budget, so the guard never acts
  free = jax.jit(make_evaluate(TINY.replace(constrained=False), env))(state, jax.random.PRNGKey(5))
  assert float(free["eval_guard_share"]) == 0.0 and float(free["eval_decision_dt"]) < 0.2 * target


def test_deterministic_envs_act_under_the_guard():
  env = TrackingProbe("constrained")
  cfg = TINY.replace(learning_starts=0, deterministic_envs=2)
  init, train_chunk, _ = make_train(cfg, env)
  state, metrics = jax.jit(train_chunk)(_short_sighted(init(jax.random.PRNGKey(6)), env))
  # the guard keeps every deployed lane's running episode mean at or above Δ
  episode = jax.device_get(state.env_state.episode)
  running = np.asarray(episode.seconds)[2:] / np.maximum(np.asarray(episode.decisions)[2:], 1)
  started = np.asarray(episode.decisions)[2:] > 0
  assert np.all(running[started] >= env.config.target_decision_dt * (1 - 1e-5))
  assert float(metrics["deterministic_decision_dt"]) >= 0.99 * env.config.target_decision_dt


def test_training_guard_keeps_collected_decisions_at_budget_and_the_dual_sees_the_policy():
  env = TrackingProbe("constrained")
  target = env.config.target_decision_dt
  cfg = TINY.replace(learning_starts=0)
  assert cfg.guard.train_budget_guard == "chunk_pooled"
  init, train_chunk, _ = make_train(cfg, env)
  state, metrics = jax.jit(train_chunk)(_short_sighted(init(jax.random.PRNGKey(7)), env))
  # the chunk's decisions, pooled over the envs, keep a mean decision time >= Δ ...
  assert float(metrics["decision_dt"]) >= target * (1 - 1e-5)
  assert float(metrics["train_guard_share"]) > 0.5
  # ... while the dual sees the policy's own short decisions, so λ rises from its start of 1
  assert float(metrics["policy_decision_dt"]) < 0.25 * target  # δ_min is 0.2·Δ
  assert float(metrics["pooled_decision_dt"]) < 0.25 * target and float(metrics["lam"]) > 1.0


def _time_bias(state, env, bias: float):
  """The actor made deterministic (its log-std at the floor) and constant: torque 0, so the probe's
  point stays within reach of its target and every episode runs to the horizon, and the time
  action's mean at ``bias`` (pre-tanh): +8 the longest δ, −8 the shortest."""
  n = env.action_size
  def edit(layer):
    layer["kernel"] = layer["kernel"] * 0.0
    layer["bias"] = layer["bias"].at[:n].set(0.0).at[n - 1].set(bias).at[n:].set(-20.0)
  return _edit_output_layer(state, edit)


def test_the_guard_keeps_every_chunk_at_budget_even_after_a_chunk_that_banked_time():
  """A chunk of the longest decisions banks time in each episode; in the next chunk the policy
  wants the shortest. The guard's credit starts again with each chunk, so the banked time is not
  spent: the second chunk's collected mean is held at Δ, and no higher."""
  env = TrackingProbe("constrained")
  target = env.config.target_decision_dt
  cfg = TINY.replace(learning_starts=0, iterations_per_chunk=10, total_env_steps=4 * 10 * 2)
  init, train_chunk, _ = make_train(cfg, env)
  step = jax.jit(train_chunk)
  state, first = step(_time_bias(init(jax.random.PRNGKey(8)), env, 8.0))
  state, second = step(_time_bias(state, env, -8.0))
  assert int(np.asarray(jax.device_get(state.env_state.episode.decisions)).min()) > 10  # the episodes span both chunks
  assert float(first["decision_dt"]) > 1.5 * target  # long decisions pass unchanged
  assert target * (1 - 1e-5) <= float(second["decision_dt"]) < 1.1 * target
  with pytest.raises(ValueError, match="train_budget_guard must be one of"):
    cfg.replace(train_budget_guard="episode").validate()


@pytest.mark.parametrize("time_map", ["log", "linear"])
def test_pooled_guard_raises_only_the_shortest_decisions_and_only_as_far_as_needed(time_map):
  cfg = EnvConfig(mode="constrained", time_map=time_map, **PROBE_CONFIG).validate()
  target, n = cfg.target_decision_dt, cfg.frame_skip
  sampling = np.array([True] * 6 + [False] * 2)  # the last two: deterministic envs, never touched
  rng = np.random.default_rng(0)
  for trial in range(40):
    u = jnp.asarray(rng.uniform(-1.0, 0.6, (8, 1)), jnp.float32)
    action = jnp.concatenate([jnp.zeros((8, 1)), u], axis=1)
    credit = jnp.float32(rng.choice([0.0, 0.5 * target, 3.0 * target]))
    out, lengthened = pooled_guard(cfg, action, credit, sampling)
    before = np.asarray(n * cfg.sim_dt_from_action(u[:, 0]))
    after = np.asarray(n * cfg.sim_dt_from_action(out[:, 1]))
    assert np.all(np.asarray(out[:, 0]) == 0.0)  # torques untouched
    assert not np.any(np.asarray(lengthened)[~sampling]) and np.array_equal(after[~sampling], before[~sampling])
    spent = float(credit) + float(np.sum(after[sampling] - target))
    if float(credit) + np.sum(before[sampling] - target) >= 0:  # enough as it is: unchanged
      assert not np.any(np.asarray(lengthened)) and np.allclose(after, before, rtol=1e-6)
      continue
    assert spent >= -1e-4 * target  # the pooled credit stays >= 0 ...
    assert spent <= 1e-3 * target  # ... and no higher than it has to be
    raised = np.asarray(lengthened)
    # one common floor, raised from below: every lengthened decision ends at it, the rest were above it
    floor = after[raised].max()
    np.testing.assert_allclose(after[raised], floor, rtol=1e-4)
    assert np.all(before[raised] < floor) and np.all(before[sampling & ~raised] >= floor * (1 - 1e-4))

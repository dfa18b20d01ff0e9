"""Contextual Δ (ctc_jax/context.py): Δ in the observation, one λ per bin of log Δ, the guards
towards each env's Δ, the deployed policy taking Δ at run time, and two budgets held at once on
the probe."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ctc_jax import TrainConfig, make_train
from ctc_jax.context import Context
from ctc_jax.deployed import pooled_guard
from ctc_jax.evaluate import make_evaluate_policy, make_sweep
from ctc_jax.policy import deployed_policy, make_policy
from ctc_jax.sac import dual as dual_lib
from ctc_jax.spec import EnvSpec
from envs.config import EnvConfig
from envs.probe import PROBE_CONFIG, TrackingProbe

CONTEXT = Context(lo=0.06, hi=0.15, bins=4)


def test_the_feature_carries_delta_and_spans_minus_one_to_one():
  targets = jnp.array([0.06, math.sqrt(0.06 * 0.15), 0.15, 0.03])
  x = CONTEXT.feature(targets)
  np.testing.assert_allclose(np.asarray(x[:3]), [-1.0, 0.0, 1.0], atol=1e-6)
  obs = CONTEXT.observe(jnp.ones((4, 3)), targets)
  assert obs.shape == (4, 4)
  np.testing.assert_allclose(np.asarray(CONTEXT.target_of(obs)), np.asarray(targets), rtol=1e-6)


def test_draws_are_log_uniform_over_the_range():
  draws = np.asarray(CONTEXT.draw(jax.random.PRNGKey(0), (200_000,)))
  assert draws.min() >= 0.06 * (1 - 1e-6) and draws.max() <= 0.15 * (1 + 1e-6)
  logs = (np.log(draws) - math.log(0.06)) / math.log(0.15 / 0.06)
  np.testing.assert_allclose(np.histogram(logs, bins=10, range=(0, 1))[0] / len(logs), 0.1, atol=0.005)
  np.testing.assert_allclose(CONTEXT.grid(3), [0.06, math.sqrt(0.06 * 0.15), 0.15], rtol=1e-6)


def test_lambda_of_delta_interpolates_the_bins_and_each_bin_counts_its_own_decisions():
  lam_bins = jnp.array([1.0, 2.0, 3.0, 4.0])
  centres = CONTEXT.bin_centres()
  np.testing.assert_allclose(centres, [-0.75, -0.25, 0.25, 0.75])
  at = lambda x: float(CONTEXT.lam(lam_bins, CONTEXT.centre * math.exp(x * CONTEXT.half_log)))
  assert at(-0.75) == pytest.approx(1.0) and at(0.0) == pytest.approx(2.5) and at(0.75) == pytest.approx(4.0)
  assert at(-1.0) == pytest.approx(1.0) and at(1.0) == pytest.approx(4.0)  # constant beyond the centres
  targets = jnp.array([0.06, 0.061, 0.15, 0.03, 0.2, 0.1])
  np.testing.assert_array_equal(np.asarray(CONTEXT.bin_of(targets)), [0, 0, 3, 0, 3, 2])
  sums = np.asarray(CONTEXT.bin_sums(jnp.array([1.0, 2.0, 3.0, 4.0, 5.0, 6.0]), targets,
                                     np.array([True, True, True, True, False, True])))
  np.testing.assert_allclose(sums, [[7.0, 3.0], [0.0, 0.0], [6.0, 1.0], [3.0, 1.0]])


def test_a_bin_without_decisions_keeps_its_multiplier():
  config = TrainConfig.of(target_decision_dt_range=(0.06, 0.15), dual_bins=2, init_lambda=1.0).dual
  state = dual_lib.init(config)
  assert state.lam.shape == (2,)
  new = dual_lib.update(config, state, jnp.array([-0.5, -0.5]), jnp.array([True, False]))
  assert float(new.lam[0]) > 1.0 and float(new.lam[1]) == 1.0 and float(new.integral[1]) == 1.0


def test_the_pooled_guard_owes_each_env_its_own_delta():
  cfg = EnvConfig(mode="constrained", **PROBE_CONFIG).validate()
  n = cfg.frame_skip
  sampling = np.array([True] * 6 + [False] * 2)
  rng = np.random.default_rng(0)
  for _ in range(30):
    target = jnp.asarray(rng.uniform(0.06, 0.15, 8), jnp.float32)
    action = jnp.stack([jnp.zeros(8), jnp.asarray(rng.uniform(-1.0, 0.3, 8), jnp.float32)], -1)
    out, lengthened = pooled_guard(cfg, action, jnp.float32(0.0), sampling, target)
    before = np.asarray(n * cfg.sim_dt_from_action(action[:, 1]))
    after = np.asarray(n * cfg.sim_dt_from_action(out[:, 1]))
    owed = float(np.sum(np.asarray(target)[sampling]))
    if before[sampling].sum() >= owed:
      assert not np.any(np.asarray(lengthened))
      continue
    assert after[sampling].sum() >= owed * (1 - 1e-4) and after[sampling].sum() <= owed * (1 + 1e-3)
    np.testing.assert_array_equal(after[~sampling], before[~sampling])


def test_contextual_delta_needs_lambda_a_reachable_range_and_the_collected_estimator():
  env = TrackingProbe("constrained")
  with pytest.raises(ValueError, match="needs λ"):
    EnvSpec.of(TrainConfig.of(target_decision_dt_range=(0.06, 0.15)), TrackingProbe("ctc"))
  with pytest.raises(ValueError, match="must lie within"):
    EnvSpec.of(TrainConfig.of(target_decision_dt_range=(0.06, 0.2)), env)  # 1.08 · 0.2 > n·δ_max
  with pytest.raises(ValueError, match="0 < LO <= HI"):
    TrainConfig.of(target_decision_dt_range=(0.15, 0.06)).validate()
  with pytest.raises(ValueError, match="dual_estimator=collected"):
    TrainConfig.of(target_decision_dt_range=(0.06, 0.15), dual_estimator="policy").validate()
  spec = EnvSpec.of(TrainConfig.of(target_decision_dt_range=(0.06, 0.15)), env)
  assert spec.observation_size == env.observation_size + 1
  with pytest.raises(ValueError, match="give the target mean decision time"):
    spec.observe(jnp.zeros((2, env.observation_size)))


def test_two_budgets_held_at_once_on_the_probe():
  """Δ ∈ [0.06, 0.15] s, two λ bins, from λ = 1e-10 and without the training guard: the probe
  rewards short decisions, so only λ(Δ) keeps each Δ's. After the first quarter of 2 500 gradient
  steps, each bin's on-policy decisions average ≥ 0.97 of their own Δ; the deployed policy,
  given Δ at run time, follows it (its guard-free rule longer at the longer Δ), and under its
  guard every episode's mean decision time is ≥ its Δ."""
  env = TrackingProbe("constrained")
  cfg = TrainConfig.of(num_envs=16, total_env_steps=16 * 25, iterations_per_chunk=25, batch_size=128,
                       updates_per_step=1, buffer_size=50_000, learning_starts=320, actor_hidden=(64, 64),
                       critic_hidden=(64, 64), actor_lr=1e-3, critic_lr=1e-3, alpha_lr=1e-3, eval_envs=8,
                       init_lambda=1e-10, train_budget_guard="off", target_decision_dt_range=(0.06, 0.15),
                       dual_bins=2)
  init, train_chunk, _ = make_train(cfg, env)
  state, chunk = jax.jit(init)(jax.random.PRNGKey(0)), jax.jit(train_chunk)
  ratios, lams = [], []
  for _ in range(100):
    state, _ = chunk(state)
    sums = np.asarray(state.bin_window).sum(0)
    ratios.append(sums[:, 0] / np.maximum(sums[:, 1], 1))
    lams.append(np.asarray(state.learner.dual.lam))
  ratios = np.array(ratios)
  assert np.max(lams) > 0.1  # λ did the work ...
  assert np.all(ratios[25:].mean(0) >= 0.97), ratios[25:].mean(0)  # ... for each budget
  policy = deployed_policy(state)
  results = {}
  for target in (0.06, 0.15):
    results[target] = jax.jit(make_evaluate_policy(cfg, env, target=target))(policy, jax.random.PRNGKey(1))
    assert float(results[target]["eval_decision_dt"]) >= target * (1 - 1e-4)
  assert float(results[0.15]["eval_rule_decision_dt_tanh_mean"]) > 1.5 * float(
      results[0.06]["eval_rule_decision_dt_tanh_mean"])
  # the sweep: every Δ at once, on the same initial states; each the same as its own evaluation
  grid = (0.05, 0.06, 0.15, 0.17)  # two of them outside the range
  swept = jax.jit(make_sweep(cfg, env, grid))(policy, jax.random.PRNGKey(1))
  assert swept["eval_return"].shape == (4,)
  for i, target in ((1, 0.06), (2, 0.15)):
    np.testing.assert_allclose(float(swept["eval_return"][i]), float(results[target]["eval_return"]), rtol=1e-4)
  assert np.all(np.asarray(swept["eval_decision_dt"]) >= np.array(grid) * (1 - 1e-4))
  with pytest.raises(ValueError, match="needs a policy trained under contextual"):
    make_sweep(TrainConfig.of(), env, grid)
  act = make_policy(cfg, EnvSpec.of(cfg, env))
  obs = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(2), 4))
  a_short = act(policy, obs.obs, obs.episode, target=0.06)[0]
  a_long = act(policy, obs.obs, obs.episode, target=jnp.full((4,), 0.15))[0]
  assert np.all(np.asarray(a_long[:, -1]) > np.asarray(a_short[:, -1]))

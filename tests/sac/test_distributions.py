"""The policy's action distribution (ctc_jax/sac/distributions.py): the tanh-Gaussian unchanged, and
the Beta time action's log-density, mode, reparameterised gradient, spread and deployed rules,
and that the dual teaches the budget through it."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

from ctc_jax import TrainConfig, make_train
from ctc_jax.deployed import deterministic_policy_action
from ctc_jax.sac.distributions import ActionDistribution, beta_params, tanh_gaussian, tanh_gaussian_entries
from envs.probe import TrackingProbe

TIME = TrackingProbe("constrained").config  # the probe's time interface: the last entry is the time action
BETA = ActionDistribution.of("beta", TIME)


def _outputs(key, batch=5, size=3):
  k1, k2 = jax.random.split(key)
  return jax.random.normal(k1, (batch, size)), jax.random.uniform(k2, (batch, size), minval=-3.0, maxval=1.0)


def test_the_tanh_gaussian_is_the_default_and_unchanged():
  mean, log_std = _outputs(jax.random.PRNGKey(0))
  eps = jax.random.normal(jax.random.PRNGKey(1), mean.shape)
  for dist in (ActionDistribution(), ActionDistribution.of("tanh_gaussian", TIME),
               ActionDistribution.of("beta", TrackingProbe("mdp").config)):  # mdp: no time action
    assert dist.time is None
    got = dist.from_noise(eps, jax.random.PRNGKey(2), mean, log_std)
    for a, b in zip(got, tanh_gaussian(eps, mean, log_std)):
      np.testing.assert_array_equal(a, b)
  with pytest.raises(ValueError, match="time_distribution must be one of"):
    ActionDistribution.of("gamma", TIME)
  with pytest.raises(ValueError, match="time_distribution must be one of"):
    TrainConfig.of(time_distribution="gamma").validate()


def test_the_beta_time_action_has_betas_log_density_and_the_torques_stay_tanh_gaussian():
  mean, log_std = _outputs(jax.random.PRNGKey(3))
  eps = jax.random.normal(jax.random.PRNGKey(4), mean.shape)
  action, log_prob = BETA.from_noise(eps, jax.random.PRNGKey(5), mean, log_std)
  torques, torque_log_prob = tanh_gaussian_entries(eps, mean, log_std)
  np.testing.assert_array_equal(action[:, :-1], torques[:, :-1])
  a, b = (np.asarray(x, np.float64) for x in beta_params(mean[:, -1], log_std[:, -1]))
  assert np.all(a >= 1) and np.all(b >= 1)
  t = np.asarray(action[:, -1], np.float64)
  assert np.all(np.abs(t) < 1)
  expected = np.sum(np.asarray(torque_log_prob[:, :-1]), -1) + stats.beta.logpdf((t + 1) / 2, a, b) - math.log(2)
  np.testing.assert_allclose(log_prob, expected, rtol=1e-4, atol=1e-4)


def test_the_deployed_beta_time_action_is_its_mode_and_expected_takes_its_mean():
  mean, log_std = jnp.array([[0.3, -0.4, 0.8]]), jnp.array([[-1.0, -0.5, -1.5]])
  a, b = (float(x[0]) for x in beta_params(mean[:, -1], log_std[:, -1]))
  grid = np.linspace(1e-4, 1 - 1e-4, 200_001)
  mode = grid[np.argmax(stats.beta.pdf(grid, a, b))]
  action = BETA.deterministic(mean, log_std)
  np.testing.assert_allclose(action[0, :-1], np.tanh(mean[0, :-1]), rtol=1e-6)
  assert float(action[0, -1]) == pytest.approx(2 * mode - 1, abs=1e-4)
  assert float(action[0, -1]) == pytest.approx(2 / (1 + math.exp(-0.8)) - 1, abs=1e-6)
  deployed, rules = deterministic_policy_action(TIME, "expected", mean, log_std, BETA)
  u_mean = 2 * a / (a + b) - 1
  assert float(rules[0, 0]) == pytest.approx(float(TIME.frame_skip * TIME.sim_dt_from_action(u_mean)), rel=1e-5)
  assert float(rules[1, 0]) == pytest.approx(float(TIME.decision_dt(action)[0]), rel=1e-6)
  assert float(deployed[0, -1]) == pytest.approx(u_mean, abs=1e-5)


def test_the_beta_sample_is_reparameterised_and_a_smaller_log_std_concentrates_it():
  n = 200_000

  def mean_time(params):
    mean = jnp.broadcast_to(jnp.array([0.0, params[0]]), (n, 2))
    log_std = jnp.broadcast_to(jnp.array([0.0, params[1]]), (n, 2))
    return BETA.sample(jax.random.PRNGKey(6), mean, log_std)[0][:, -1].mean()

  def analytic(params):
    a, b = beta_params(params[0], params[1])
    return 2 * a / (a + b) - 1

  params = jnp.array([0.7, -0.8])
  assert float(mean_time(params)) == pytest.approx(float(analytic(params)), abs=3e-3)
  np.testing.assert_allclose(jax.grad(mean_time)(params), jax.grad(analytic)(params), rtol=0.05, atol=2e-3)
  spreads = []
  for log_std in (-0.5, -1.5, -2.5):
    t = BETA.sample(jax.random.PRNGKey(7), jnp.zeros((n, 2)), jnp.full((n, 2), log_std))[0][:, -1]
    a, b = beta_params(jnp.float32(0.0), jnp.float32(log_std))
    variance = 4 * a * b / ((a + b) ** 2 * (a + b + 1))
    assert float(t.var()) == pytest.approx(float(variance), rel=0.03)
    spreads.append(float(t.var()))
  assert spreads[0] > spreads[1] > spreads[2]


def test_the_dual_teaches_the_budget_through_a_beta_time_action():
  """Decisions started 20 % short of Δ (the Beta's mode there in every state), λ from 1e-10, no
  guard: the pooled on-policy decision time is back at 0.97·Δ within 2 500 gradient steps."""
  target = 0.1
  env = TrackingProbe("constrained", target_decision_dt=target, time_map="linear")
  cfg = TrainConfig.of(num_envs=16, total_env_steps=16 * 25, iterations_per_chunk=25, batch_size=128,
                       updates_per_step=1, buffer_size=50_000, learning_starts=320, actor_hidden=(64, 64),
                       critic_hidden=(64, 64), target_entropy=0.0, actor_lr=1e-3, critic_lr=1e-3,
                       alpha_lr=1e-3, init_lambda=1e-10, eval_envs=8, train_budget_guard="off",
                       time_distribution="beta")
  init, train_chunk, _ = make_train(cfg, env)
  state = jax.jit(init)(jax.random.PRNGKey(0))
  u = float(env.config.action_from_sim_dt(0.8 * target / env.config.frame_skip))
  params = jax.tree.map(lambda x: x, state.learner.actor_params)
  layers = params["params"]["MLP_0"]
  last = layers[sorted(layers)[-1]]
  last["kernel"] = last["kernel"].at[:, env.action_size - 1].set(0.0)
  last["bias"] = last["bias"].at[env.action_size - 1].set(math.log((u + 1) / (1 - u)))  # mode (u + 1)/2
  spread = 2 * env.action_size - 1  # the raw log_std output of the time action: log_std = -3 (κ ≈ 400)
  last["kernel"] = last["kernel"].at[:, spread].set(0.0)
  last["bias"] = last["bias"].at[spread].set(math.atanh(2 / 3.5 - 1))
  state = state.replace(learner=state.learner.replace(actor_params=params))
  chunk, pooled = jax.jit(train_chunk), []
  for _ in range(100):
    state, m = chunk(state)
    pooled.append(float(m["pooled_decision_dt"]))
  pooled = np.array(pooled)
  (low,) = np.flatnonzero(pooled < 0.97 * target)[:1]  # it did fall short once the policy acted
  assert low <= 4, pooled.round(4)
  reached = np.flatnonzero(pooled >= 0.97 * target)
  reached = reached[reached > low]
  assert len(reached) and (reached[0] - low) * 25 <= 2500, pooled.round(4)
  assert pooled[reached[0]:].mean() >= 0.94 * target

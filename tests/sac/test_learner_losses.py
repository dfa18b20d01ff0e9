"""Loss functions of ctc_jax.sac.losses against hand-computed values (paper Eqs. 11-14)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ctc_jax.sac import losses
from ctc_jax.collect import transition
from ctc_jax.sac.config import TrainConfig
from ctc_jax.sac.terms import Terms
from ctc_jax.spec import EnvSpec
from envs.probe import TrackingProbe


def test_discount_is_gamma_to_the_decision_time_over_reference():
  d = losses.decision_discount(0.81, jnp.array([0.004, 0.008, 0.016]), 0.008, learns_dt=True)
  np.testing.assert_allclose(d, [0.9, 0.81, 0.81**2], rtol=1e-6)


def test_mdp_discount_is_exactly_gamma():
  d = losses.decision_discount(0.99, jnp.array([0.0080001, 0.5]), 0.008, learns_dt=False)
  np.testing.assert_array_equal(d, [np.float32(0.99)] * 2)


def test_critic_target_bootstraps_soft_value_with_penalty():
  # y = 1 + 0.9 * (10 - 0.5*1 + 2*(-0.5)) = 1 + 0.9 * 8.5
  y = losses.critic_target(reward=jnp.array([1.0]), terminal=jnp.array([0.0]),
                           discount=jnp.array([0.9]), next_q_min=jnp.array([10.0]),
                           next_log_prob=jnp.array([1.0]), next_penalty=jnp.array([-0.5]),
                           alpha=0.5, lam=2.0)
  np.testing.assert_allclose(y, [8.65], rtol=1e-6)


def test_critic_target_does_not_bootstrap_terminal():
  y = losses.critic_target(jnp.array([1.0, 1.0]), jnp.array([1.0, 0.0]), jnp.array([0.9, 0.9]),
                           jnp.array([10.0, 10.0]), jnp.zeros(2), jnp.zeros(2), 0.5, 0.0)
  np.testing.assert_allclose(y, [1.0, 10.0], rtol=1e-6)


def _fake_next_state(terminal, truncation):
  class S:
    pass
  s = S()
  n = len(terminal)
  s.obs = s.final_obs = jnp.zeros((n, 4))
  s.reward, s.decision_dt = jnp.ones(n), jnp.full((n,), 0.1)
  s.terminal, s.truncation = jnp.array(terminal), jnp.array(truncation)
  s.done = s.terminal | s.truncation
  return s


def test_truncation_is_stored_as_bootstrapping_and_terminal_is_not():
  nxt = _fake_next_state([False, True], [True, False])
  t = transition(nxt, jnp.zeros((2, 2)), nxt)
  np.testing.assert_array_equal(t.terminal, [0.0, 1.0])


def test_critic_loss_is_half_squared_error_summed_over_twins():
  q = jnp.array([[1.0, 2.0], [0.0, 2.0]])
  assert float(losses.critic_loss(q, jnp.array([2.0, 2.0]))) == pytest.approx(0.5 * (0.5 + 2.0))


def test_actor_loss_includes_lambda_times_penalty():
  loss = losses.actor_loss(q_min=jnp.array([1.0, 3.0]), log_prob=jnp.array([2.0, 0.0]),
                           penalty=jnp.array([0.5, -0.25]), alpha=0.5, lam=2.0)
  # mean(0.5*lp - q - 2*pen) = mean([1 - 1 - 1, 0 - 3 + 0.5]) = mean([-1, -2.5])
  assert float(loss) == pytest.approx(-1.75)
  grad_pen = jax.grad(lambda p: losses.actor_loss(jnp.zeros(2), jnp.zeros(2), p, 0.5, 2.0))(jnp.zeros(2))
  np.testing.assert_allclose(grad_pen, [-1.0, -1.0])  # descent lengthens decisions when λ > 0


def test_penalty_maps_time_action_to_decision_time_over_target():
  terms = Terms(TrainConfig(), EnvSpec.of(TrainConfig(), TrackingProbe("constrained")))
  # Probe: n=4, δ ∈ [0.005, 0.05], Δ = 0.1, log map centred on Δ/n = 0.025:
  # u=-1: 0.02/0.1-1; u=0: 0.1/0.1-1; u=1/2: 4·sqrt(0.025·0.05)/0.1-1; u=+1: 0.2/0.1-1.
  pen = terms.penalty(jnp.array([[0.0, -1.0], [0.0, 0.0], [0.0, 0.5], [0.0, 1.0]]))
  np.testing.assert_allclose(pen, [-0.8, 0.0, 4 * np.sqrt(0.025 * 0.05) / 0.1 - 1, 1.0], rtol=1e-5, atol=1e-6)


def test_temperature_loss_gradient_lowers_alpha_when_entropy_exceeds_target():
  g = jax.grad(losses.temperature_loss)(jnp.log(0.5), jnp.array([-3.0]), -5.0)  # entropy 3 > -5
  assert float(g) == pytest.approx(0.5 * (3.0 + 5.0))


def test_entropy_per_time_scales_the_bonus_by_the_decision_time():
  # w' = 2: y = 1 + 0.9 * (10 - 2*0.5*1) ; w = 1 reproduces the per-decision target
  y = losses.critic_target(jnp.array([1.0]), jnp.array([0.0]), jnp.array([0.9]), jnp.array([10.0]),
                           jnp.array([1.0]), jnp.array([0.0]), 0.5, 0.0, next_entropy_weight=2.0)
  np.testing.assert_allclose(y, [1.0 + 0.9 * 9.0], rtol=1e-6)
  loss = losses.actor_loss(jnp.zeros(1), jnp.array([2.0]), jnp.zeros(1), 0.5, 0.0, entropy_weight=3.0)
  assert float(loss) == pytest.approx(3.0)


def test_twin_critics_compute_two_separate_mlps_with_their_own_weights():
  from ctc_jax.sac.networks import MLP, TwinCritic
  obs, act = jax.random.normal(jax.random.PRNGKey(0), (5, 4)), jax.random.uniform(jax.random.PRNGKey(1), (5, 2))
  twins = TwinCritic((8, 8))
  params = twins.init(jax.random.PRNGKey(2), obs, act)
  stacked = params["params"]["VmapMLP_0"]
  x = jnp.concatenate([obs, act], axis=-1)
  q_separate = jnp.stack([MLP((8, 8), 1).apply({"params": jax.tree.map(lambda w: w[i], stacked)}, x)[..., 0]
                          for i in range(2)])
  q = twins.apply(params, obs, act)
  assert q.shape == (2, 5)
  np.testing.assert_allclose(q, q_separate, rtol=1e-5, atol=1e-6)
  assert not np.allclose(q[0], q[1])  # two critics, not one drawn twice


def test_hl_gauss_is_a_distribution_whose_mean_is_the_target_inside_the_support():
  atoms = np.linspace(-10.0, 10.0, 51)
  probs = np.asarray(losses.hl_gauss(jnp.array([-3.3, 0.0, 7.1, 25.0]), -10.0, 10.0, 51))
  np.testing.assert_allclose(probs.sum(-1), 1.0, rtol=1e-6)
  np.testing.assert_allclose(probs[:3] @ atoms, [-3.3, 0.0, 7.1], atol=1e-3)
  assert probs[3] @ atoms > 9.8 and probs[3, -1] > 0.5  # beyond the support: clipped to its end


def test_categorical_critic_loss_is_least_at_the_target_distribution():
  target = losses.hl_gauss(jnp.array([1.0, -2.0]), -5.0, 5.0, 11)
  exact = jnp.log(target + 1e-12)[None].repeat(2, axis=0)  # two critics
  entropy = -jnp.sum(target * jnp.log(target + 1e-12), -1).mean() * 2
  assert float(losses.categorical_critic_loss(exact, target)) == pytest.approx(float(entropy), abs=1e-4)
  assert float(losses.categorical_critic_loss(jnp.zeros((2, 2, 11)), target)) > float(entropy) + 0.1

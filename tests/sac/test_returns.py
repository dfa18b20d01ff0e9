"""n-step returns (ctc_jax/sac/returns.py) against hand-computed sequences with mixed δ, and the
replay's windows they are built from (ctc_jax/buffer.sample_windows)."""

import jax
import jax.numpy as jnp
import numpy as np

from ctc_jax import replay
from ctc_jax.sac import losses, returns

GAMMA, REF, TARGET = 0.81, 0.008, 0.008
DT = np.array([0.004, 0.008, 0.016, 0.008], np.float32)  # discounts 0.9, 0.81, 0.6561, 0.81
DISCOUNT = lambda dt: losses.decision_discount(GAMMA, dt, REF, learns_dt=True)
PENALTY = lambda dt: losses.time_penalty(dt, TARGET)  # -0.5, 0, 1, 0


def _window(done_at=None, terminal=False, stored=4, cases=1):
  """One window of 4 decisions with rewards 1-4 and next observations 10-13, ``done_at`` the
  decision that ends the episode (terminal or truncated), ``stored`` decisions available."""
  n = len(DT)
  done = np.zeros(n, np.float32)
  if done_at is not None:
    done[done_at] = 1.0
  col = lambda x: jnp.asarray(np.repeat(np.asarray(x, np.float32)[:, None], cases, axis=1))
  window = replay.Transition(
      obs=col(np.arange(n))[..., None], action=col(np.arange(n) + 0.5)[..., None],
      reward=col([1.0, 2.0, 3.0, 4.0]), next_obs=col(np.arange(n) + 10.0)[..., None],
      terminal=col(done if terminal else np.zeros(n)), decision_dt=col(DT), done=col(done))
  available = jnp.asarray(np.repeat((np.arange(n) < stored)[:, None], cases, axis=1))
  return returns.n_step(window, available, DISCOUNT, PENALTY)


def _check(batch, reward, discount, penalty, terminal, next_obs):
  np.testing.assert_allclose(batch.reward, [reward], rtol=1e-6)
  np.testing.assert_allclose(batch.discount, [discount], rtol=1e-6)
  np.testing.assert_allclose(batch.penalty, [penalty], rtol=1e-6, atol=1e-7)
  np.testing.assert_array_equal(batch.terminal, [terminal])
  np.testing.assert_array_equal(batch.next_obs[:, 0], [next_obs])
  np.testing.assert_array_equal(batch.obs[:, 0], [0.0])  # the first decision's s and a
  np.testing.assert_array_equal(batch.action[:, 0], [0.5])


def test_n_step_sums_discounted_rewards_over_the_whole_window():
  _check(_window(), reward=1 + 0.9 * 2 + 0.9 * 0.81 * 3 + 0.9 * 0.81 * 0.6561 * 4,
         discount=0.9 * 0.81 * 0.6561 * 0.81, penalty=0.9 * 0.0 + 0.9 * 0.81 * 1.0 + 0.9 * 0.81 * 0.6561 * 0.0,
         terminal=0.0, next_obs=13.0)


def test_n_step_stops_at_a_termination_without_bootstrap():
  _check(_window(done_at=1, terminal=True), reward=1 + 0.9 * 2, discount=0.9 * 0.81, penalty=0.0,
         terminal=1.0, next_obs=11.0)


def test_n_step_stops_at_a_truncation_and_bootstraps_from_its_final_observation():
  _check(_window(done_at=2), reward=1 + 0.9 * 2 + 0.9 * 0.81 * 3, discount=0.9 * 0.81 * 0.6561,
         penalty=0.9 * 0.81 * 1.0, terminal=0.0, next_obs=12.0)


def test_n_step_stops_at_the_newest_stored_decision():
  _check(_window(stored=2), reward=1 + 0.9 * 2, discount=0.9 * 0.81, penalty=0.0, terminal=0.0,
         next_obs=11.0)


def test_n_step_of_a_decision_that_ends_its_episode_is_the_one_step_return():
  batch = _window(done_at=0, terminal=True)
  one = returns.one_step(jax.tree.map(lambda x: x[0], replay.Transition(
      obs=jnp.zeros((1, 1, 1)), action=jnp.full((1, 1, 1), 0.5), reward=jnp.ones((1, 1)),
      next_obs=jnp.full((1, 1, 1), 10.0), terminal=jnp.ones((1, 1)), decision_dt=jnp.full((1, 1), DT[0]),
      done=jnp.ones((1, 1)))), DISCOUNT)
  for field in ("reward", "discount", "terminal", "next_obs", "penalty"):
    np.testing.assert_allclose(getattr(batch, field), getattr(one, field), rtol=1e-6, err_msg=field)


def test_mdp_n_step_discount_is_gamma_to_the_decisions_used():
  mdp = lambda dt: losses.decision_discount(0.99, dt, REF, learns_dt=False)
  window = replay.Transition(obs=jnp.zeros((3, 1, 1)), action=jnp.zeros((3, 1, 1)), reward=jnp.ones((3, 1)),
                             next_obs=jnp.zeros((3, 1, 1)), terminal=jnp.zeros((3, 1)),
                             decision_dt=jnp.full((3, 1), 0.008), done=jnp.zeros((3, 1)))
  batch = returns.n_step(window, jnp.ones((3, 1), bool), mdp, lambda dt: jnp.zeros_like(dt))
  np.testing.assert_allclose(batch.discount, [0.99**3], rtol=1e-6)
  np.testing.assert_allclose(batch.reward, [1 + 0.99 + 0.99**2], rtol=1e-6)


def _one(value, done=0.0):
  v = jnp.array([value], jnp.float32)
  return replay.Transition(obs=v[:, None], action=v[:, None], reward=v, next_obs=v[:, None],
                           terminal=jnp.zeros(1), decision_dt=jnp.full((1,), 0.008), done=jnp.array([done]))


def test_windows_follow_their_column_across_the_ring_and_end_at_the_newest():
  state = replay.init(5, _one(0.0))
  for value in range(1, 8):  # 7 inserts into 5 slots: the ring holds 3..7, the newest 7
    state = replay.insert(state, _one(float(value)), valid=jnp.array([True]))
  window, available = replay.sample_windows(state, jax.random.PRNGKey(0), 200, 3)
  first = np.asarray(window.reward[0])
  assert set(first) == {3.0, 4.0, 5.0, 6.0, 7.0}
  for j in range(3):
    ok = np.asarray(available[j])
    np.testing.assert_array_equal(ok, first + j <= 7.0)  # offset j is stored only up to the newest
    np.testing.assert_array_equal(np.asarray(window.reward[j])[ok], first[ok] + j)  # consecutive decisions


def test_a_masked_transition_ends_the_window_before_it():
  state = replay.init(6, _one(0.0))
  state = replay.insert(state, _one(1.0), valid=jnp.array([True]))
  state = replay.insert(state, _one(2.0), valid=jnp.array([True]))
  state = replay.insert(state, _one(-999.0), valid=jnp.array([False]))  # a blow-up: not stored
  state = replay.insert(state, _one(3.0), valid=jnp.array([True]))  # the reset episode's first
  np.testing.assert_array_equal(state.data.done[:3, 0], [0.0, 1.0, 0.0])
  window, available = replay.sample_windows(state, jax.random.PRNGKey(1), 64, 3)
  batch = returns.n_step(window, available, DISCOUNT, PENALTY)
  starts = np.asarray(window.reward[0])
  np.testing.assert_allclose(np.asarray(batch.reward)[starts == 2.0], 2.0)  # 3 is another episode
  np.testing.assert_allclose(np.asarray(batch.reward)[starts == 1.0], 1.0 + 2.0 * 0.81)

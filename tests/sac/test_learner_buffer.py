"""Replay buffer: per-environment rings, masking of non-finite transitions, sampling."""

import jax
import jax.numpy as jnp
import numpy as np

from ctc_jax import replay
from ctc_jax import normalizer as obs_norm


def _batch(value, num_envs=2):
  v = jnp.full((num_envs,), value, jnp.float32) + jnp.arange(num_envs) * 100
  return replay.Transition(obs=v[:, None], action=v[:, None], reward=v, next_obs=v[:, None],
                           terminal=jnp.zeros(num_envs), decision_dt=jnp.full((num_envs,), 0.01),
                           done=jnp.zeros(num_envs))


def test_append_wraps_and_overwrites_oldest():
  state = replay.init(3, _batch(0.0))
  for value in range(1, 6):  # 5 inserts into 3 slots: 4, 5 overwrite 1, 2
    state = replay.insert(state, _batch(float(value)), valid=jnp.array([True, True]))
  np.testing.assert_array_equal(state.data.reward[:, 0], [4.0, 5.0, 3.0])
  np.testing.assert_array_equal(state.data.reward[:, 1], [104.0, 105.0, 103.0])
  np.testing.assert_array_equal(state.count, [3, 3])
  np.testing.assert_array_equal(state.ptr, [2, 2])


def test_masked_transitions_are_not_inserted_and_never_sampled():
  state = replay.init(4, _batch(0.0))
  state = replay.insert(state, _batch(1.0), valid=jnp.array([True, True]))
  state = replay.insert(state, _batch(-999.0), valid=jnp.array([True, False]))
  state = replay.insert(state, _batch(2.0), valid=jnp.array([True, True]))
  np.testing.assert_array_equal(state.count, [3, 2])
  np.testing.assert_array_equal(state.data.reward[:2, 1], [101.0, 102.0])  # 2.0 took the masked slot
  sample = replay.sample(state, jax.random.PRNGKey(0), 4096)
  rewards = set(np.asarray(sample.reward).tolist())
  assert -899.0 not in rewards  # column 1's masked -999 + 100
  assert rewards == {1.0, -999.0, 2.0, 101.0, 102.0}  # column 0 kept its (finite) -999 row


def test_sample_only_reads_filled_slots():
  state = replay.init(10, _batch(0.0))
  state = replay.insert(state, _batch(7.0), valid=jnp.array([True, True]))
  sample = replay.sample(state, jax.random.PRNGKey(1), 512)
  assert set(np.asarray(sample.reward).tolist()) == {7.0, 107.0}


def test_sharded_sampling_draws_each_shard_from_its_own_columns():
  state = replay.init(2, _batch(0.0, num_envs=4))
  state = replay.insert(state, _batch(1.0, num_envs=4), valid=jnp.ones(4, bool))
  sample = replay.sample(state, jax.random.PRNGKey(2), 64, num_shards=2)
  first, second = np.asarray(sample.reward[:32]), np.asarray(sample.reward[32:])
  assert set(first.tolist()) <= {1.0, 101.0} and set(second.tolist()) <= {201.0, 301.0}


def test_batches_in_one_gather_keep_each_shards_block_and_are_independent_draws():
  state = replay.init(2, _batch(0.0, num_envs=4))
  state = replay.insert(state, _batch(1.0, num_envs=4), valid=jnp.ones(4, bool))
  batches = replay.sample_batches(state, jax.random.PRNGKey(5), 8, 64, num_shards=2)
  reward = np.asarray(batches.reward)
  assert reward.shape == (8, 64) and batches.obs.shape[:2] == (8, 64)
  # in every batch, the first half comes from shard 0's columns and the second from shard 1's
  assert set(reward[:, :32].ravel().tolist()) == {1.0, 101.0}
  assert set(reward[:, 32:].ravel().tolist()) == {201.0, 301.0}
  assert len({tuple(row) for row in reward}) == 8  # not one batch repeated


def test_recent_sampling_reads_only_the_newest_window_across_the_wrap():
  state = replay.init(4, _batch(0.0))
  for value in range(1, 7):  # 6 inserts into 4 slots: the ring holds 3, 4, 5, 6; newest two 5, 6
    state = replay.insert(state, _batch(float(value)), valid=jnp.array([True, value != 6]))
  sample = replay.sample_recent(state, jax.random.PRNGKey(3), 2048, window=2)
  # column 1 skipped the masked 6: its newest two are 4 and 5
  assert set(np.asarray(sample.reward).tolist()) == {5.0, 6.0, 104.0, 105.0}
  sample = replay.sample_recent(state, jax.random.PRNGKey(3), 2048, window=1, num_shards=2)
  assert set(np.asarray(sample.reward[:1024]).tolist()) == {6.0}
  assert set(np.asarray(sample.reward[1024:]).tolist()) == {105.0}


def test_recent_sampling_with_fewer_stored_than_the_window_reads_what_is_there():
  state = replay.insert(replay.init(8, _batch(0.0)), _batch(7.0), valid=jnp.array([True, True]))
  sample = replay.sample_recent(state, jax.random.PRNGKey(4), 256, window=5)
  assert set(np.asarray(sample.reward).tolist()) == {7.0, 107.0}


def test_normalizer_matches_numpy_mean_and_variance():
  data = jax.random.normal(jax.random.PRNGKey(3), (300, 3)) * jnp.array([1.0, 5.0, 0.1]) + 2.0
  state = obs_norm.init(3)
  for chunk in jnp.split(data, 3):
    state = obs_norm.update(state, chunk)
  np.testing.assert_allclose(state.mean, np.mean(data, 0), rtol=1e-4)
  np.testing.assert_allclose(state.var, np.var(data, 0), rtol=1e-3)


def test_normalizer_keeps_a_feature_whose_statistics_would_overflow():
  state = obs_norm.init(2)
  state = obs_norm.update(state, jnp.array([[0.0, 1e20]] + [[1.0, 1.0]] * 7))  # 1e20**2 is inf in float32
  assert np.all(np.isfinite(state.var)) and float(state.var[1]) == 1.0 and float(state.mean[1]) == 0.0
  np.testing.assert_allclose(state.mean[0], 7 / 8, rtol=1e-4)  # the other feature is merged as usual
  for _ in range(3):
    state = obs_norm.update(state, jnp.array([[0.0, 2.0], [2.0, 4.0]]))
  assert np.all(np.isfinite(state.var)) and float(state.mean[1]) > 1.0  # and it keeps learning

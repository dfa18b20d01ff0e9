"""On-device replay: one ring per environment, laid out as arrays of shape (slots, num_envs, ...).

Why one ring per environment: every iteration brings exactly one decision per environment, so
insertion is a per-column write and the environment axis can be sharded across devices exactly
like the environment batch (no transition ever crosses devices on insertion). Each column has its
own write pointer, so a masked (non-finite) transition is simply not written and its column's
pointer does not advance: masked transitions can never be sampled.

Sampling draws, per device shard, a column uniformly and then a filled slot of that column
uniformly. Columns differ in fill only by their masked transitions (rare blow-ups), so this is
uniform over stored transitions up to that difference.
"""

from __future__ import annotations

import flax.struct
import jax
import jax.numpy as jnp


@flax.struct.dataclass
class Transition:
  obs: jax.Array
  action: jax.Array  # the full action in [-1, 1] (torques, then the time action u)
  reward: jax.Array
  next_obs: jax.Array  # EnvState.final_obs: the true s' (before any auto-reset)
  terminal: jax.Array  # float32 1/0: no bootstrap (truncation is not stored: it bootstraps)
  decision_dt: jax.Array  # n·δ of the decision (s), for the discount γ^(n·δ/Δ_ref)
  done: jax.Array  # float32 1/0: the episode ended here (terminal, truncated, or cut by a masked
  # blow-up after it): an n-step return stops here


@flax.struct.dataclass
class BufferState:
  data: Transition  # leaves (slots, num_envs, ...)
  ptr: jax.Array  # (num_envs,) int32: next slot to write per column
  count: jax.Array  # (num_envs,) int32: valid transitions stored per column (<= slots)


def init(slots: int, example: Transition) -> BufferState:
  """An empty buffer; ``example`` is one batch of transitions, leaves (num_envs, ...)."""
  num_envs = jax.tree.leaves(example)[0].shape[0]
  data = jax.tree.map(lambda x: jnp.zeros((slots,) + x.shape, x.dtype), example)
  zeros = jnp.zeros((num_envs,), jnp.int32)
  return BufferState(data=data, ptr=zeros, count=zeros)


def slots(state: BufferState) -> int:
  return jax.tree.leaves(state.data)[0].shape[0]


def insert(state: BufferState, batch: Transition, valid: jax.Array) -> BufferState:
  """Writes transition e of ``batch`` into column e where ``valid[e]``; full rings overwrite their oldest."""
  capacity = slots(state)

  def write_column(column, ptr, x, ok):
    return column.at[ptr].set(jnp.where(ok, x, column[ptr]))

  def write_leaf(leaf, x):
    return jax.vmap(write_column, in_axes=(1, 0, 0, 0), out_axes=1)(leaf, state.ptr, x, valid)

  data = jax.tree.map(write_leaf, state.data, batch)
  # a masked transition leaves a gap in its column: the decision stored before it ends a window
  prev = (state.ptr - 1) % capacity
  cut = ~valid & (state.count > 0)
  mark = lambda column, p, c: column.at[p].set(jnp.where(c, 1.0, column[p]))
  data = data.replace(done=jax.vmap(mark, in_axes=(1, 0, 0), out_axes=1)(data.done, prev, cut))
  step = valid.astype(jnp.int32)
  return BufferState(data=data, ptr=(state.ptr + step) % capacity,
                     count=jnp.minimum(state.count + step, capacity))


def sample(state: BufferState, key: jax.Array, batch_size: int, num_shards: int = 1) -> Transition:
  """``batch_size`` transitions, leaves (batch_size, ...); shard d draws only from its own columns.

  With ``num_shards`` = the number of devices, the gather is batched over the shard axis, so with
  the environment axis sharded every device reads only its local columns.
  """
  slot, col = _draw(state, key, batch_size, num_shards)
  return _gather(state.data, slot, col, batch_size, num_shards)


def sample_windows(state: BufferState, key: jax.Array, batch_size: int, n: int,
                   num_shards: int = 1) -> tuple[Transition, jax.Array]:
  """Like ``sample``, but each draw with the ``n - 1`` transitions stored after it in its column:
  (leaves (n, batch_size, ...), ``available`` (n, batch_size) bool), where window offset j is
  available if that many transitions were stored after the draw (the newest has none after it)."""
  slot, col = _draw(state, key, batch_size, num_shards)
  capacity = slots(state)
  ptr = jnp.take_along_axis(state.ptr.reshape(num_shards, -1), col, axis=1)
  age = ((ptr - 1 - slot) % capacity).reshape(-1)  # transitions stored after the draw
  offsets = jnp.arange(n, dtype=jnp.int32)
  window = jax.vmap(lambda j: _gather(state.data, (slot + j) % capacity, col, batch_size, num_shards))(offsets)
  return window, offsets[:, None] <= age[None, :]


def _draw(state: BufferState, key: jax.Array, batch_size: int, num_shards: int):
  """(slot, column) of ``batch_size`` uniform draws, both (num_shards, batch_size/num_shards)."""
  num_envs = state.ptr.shape[0]
  per_shard, cols = batch_size // num_shards, num_envs // num_shards
  key_col, key_slot = jax.random.split(key)
  col = jax.random.randint(key_col, (num_shards, per_shard), 0, cols)
  count = state.count.reshape(num_shards, cols)
  filled = jnp.maximum(jnp.take_along_axis(count, col, axis=1), 1)
  slot = jnp.floor(jax.random.uniform(key_slot, (num_shards, per_shard)) * filled).astype(jnp.int32)
  return jnp.minimum(slot, filled - 1), col


def batches_of(draws, num_batches: int, batch_size: int, num_shards: int = 1):
  """``num_batches * batch_size`` draws (leaves (draw, ...), laid out as ``sample`` lays them:
  shard d's in block d) as ``num_batches`` batches laid out like ``sample``'s: leaves
  (num_batches, batch_size, ...)."""
  per_shard = batch_size // num_shards

  def arrange(leaf):  # (shard, batch, draw) -> (batch, shard, draw)
    x = leaf.reshape((num_shards, num_batches, per_shard) + leaf.shape[1:])
    return jnp.swapaxes(x, 0, 1).reshape((num_batches, batch_size) + leaf.shape[1:])

  return jax.tree.map(arrange, draws)


def sample_batches(state: BufferState, key: jax.Array, num_batches: int, batch_size: int,
                   num_shards: int = 1) -> Transition:
  """``num_batches`` independent ``sample`` batches in one gather: leaves (num_batches,
  batch_size, ...), each batch laid out like ``sample``'s (shard d's draws in block d)."""
  return batches_of(sample(state, key, num_batches * batch_size, num_shards), num_batches, batch_size,
                    num_shards)


def sample_recent(state: BufferState, key: jax.Array, batch_size: int, window: int,
                  num_shards: int = 1) -> Transition:
  """Like ``sample``, but only from each column's newest ``window`` transitions (the decisions of
  the last ``window`` iterations, less any masked ones)."""
  num_envs, capacity = state.ptr.shape[0], slots(state)
  per_shard, cols = batch_size // num_shards, num_envs // num_shards
  key_col, key_age = jax.random.split(key)
  col = jax.random.randint(key_col, (num_shards, per_shard), 0, cols)
  take = lambda x: jnp.take_along_axis(x.reshape(num_shards, cols), col, axis=1)
  recent = jnp.maximum(jnp.minimum(take(state.count), window), 1)
  age = jnp.floor(jax.random.uniform(key_age, (num_shards, per_shard)) * recent).astype(jnp.int32)
  slot = (take(state.ptr) - 1 - jnp.minimum(age, recent - 1)) % capacity
  return _gather(state.data, slot, col, batch_size, num_shards)


def _gather(data: Transition, slot: jax.Array, col: jax.Array, batch_size: int,
            num_shards: int) -> Transition:
  """Leaves (batch_size, ...) of the (slot, column) pairs, both (num_shards, batch_size/num_shards)."""
  cols = jax.tree.leaves(data)[0].shape[1] // num_shards

  def gather(leaf):
    shards = leaf.reshape((leaf.shape[0], num_shards, cols) + leaf.shape[2:])
    picked = jax.vmap(lambda x, s, c: x[s, c], in_axes=(1, 0, 0))(shards, slot, col)
    return picked.reshape((batch_size,) + leaf.shape[2:])

  return jax.tree.map(gather, data)

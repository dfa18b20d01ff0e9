"""State types of the CTC environments: what one batch element carries from decision to decision."""

from __future__ import annotations

from typing import Any

import flax.struct
import jax
import jax.numpy as jnp
from mujoco import mjx


@flax.struct.dataclass
class EpisodeStats:
  """Running totals of one episode (physical time and the sum of decision times are the same
  quantity here, ``seconds``: each decision adds its own ``frame_skip * sim_dt``)."""

  decisions: jax.Array  # int32
  seconds: jax.Array  # physical time elapsed in the episode (s)
  ret: jax.Array  # undiscounted return, CTC-scaled rewards

  @classmethod
  def zeros(cls, dtype=jnp.float32) -> "EpisodeStats":
    return cls(decisions=jnp.zeros((), jnp.int32), seconds=jnp.zeros((), dtype),
               ret=jnp.zeros((), dtype))

  @property
  def mean_decision_dt(self) -> jax.Array:
    return self.seconds / jnp.maximum(self.decisions, 1)

  def advance(self, decision_dt: jax.Array, reward: jax.Array) -> "EpisodeStats":
    """The totals after one more decision of ``decision_dt`` seconds paying ``reward``."""
    return EpisodeStats(decisions=self.decisions + 1, seconds=self.seconds + decision_dt,
                        ret=self.ret + reward)

  def roll(self, done: jax.Array, last: "EpisodeStats") -> tuple["EpisodeStats", "EpisodeStats"]:
    """(running, last finished) after a decision: a finished episode becomes the last one and
    the running totals restart from zero."""
    pick = lambda a, b: jax.tree.map(lambda x, y: jnp.where(done, x, y), a, b)
    return pick(EpisodeStats.zeros(self.seconds.dtype), self), pick(self, last)


@flax.struct.dataclass
class EnvState:
  """One element's state after a decision (or a reset).

  ``obs`` is the observation the policy acts on next (after an auto-reset it is the new episode's
  first observation); ``final_obs`` is the observation the decision actually led to, from before
  any auto-reset, so truncated episodes can be bootstrapped. ``terminal`` (the task's unhealthy
  rule, or a blow-up) and ``truncation`` (physical time reached H) never both hold.
  """

  data: mjx.Data
  obs: jax.Array
  final_obs: jax.Array
  reward: jax.Array  # r_ori * sim_dt / sim_dt_ori
  terminal: jax.Array  # bool
  truncation: jax.Array  # bool
  nonfinite: jax.Array  # bool: the physics blew up in this decision; drop the transition
  sim_dt: jax.Array  # physics timestep δ used by this decision (s)
  decision_dt: jax.Array  # frame_skip * sim_dt (s)
  episode: EpisodeStats  # the running episode (zeros right after a reset)
  last_episode: EpisodeStats  # the most recently finished episode
  episodes_done: jax.Array  # int32: finished episodes since the first reset
  blowups: jax.Array  # int32: resets caused by a non-finite state since the first reset
  key: jax.Array  # PRNG key for the next auto-reset
  info: dict[str, Any]  # task-specific carried values (e.g. position before the decision)

  @property
  def done(self) -> jax.Array:
    return self.terminal | self.truncation

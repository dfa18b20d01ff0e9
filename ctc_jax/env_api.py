"""What the learner needs from an environment, and nothing more (``envs.CTCEnv`` and the probe in
``envs/probe.py`` both provide it; ``tests/envs/test_envs.py`` checks that they do).

The learner never reads the action layout itself: the time action's meaning (which entry, which
map to δ, the warm-up rule) is the env config's business, through the methods below.
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import jax


@runtime_checkable
class TimeConfig(Protocol):
  """``env.config``: the time interface (seconds; batched over leading axes)."""
  mode: str  # "mdp", "ctc" or "constrained"
  learns_dt: bool  # whether the last action entry is a time action
  frame_skip: int  # n: physics steps per decision
  decision_dt_ori: float  # Δ_ref = n·δ_ori (the discount's unit)
  decision_dt_min: float  # n·δ_min: the shortest decision
  decision_dt_max: float  # n·δ_max: the longest decision
  sim_dt_max: float  # δ_max
  backend: str  # the physics backend: MJX's "jax" is stepped in env chunks, "warp" whole
  target_decision_dt: float  # Δ of the constraint
  max_decisions: int  # static bound on decisions per episode (H / the shortest decision, + 1)
  episode_seconds: float  # H

  def decision_dt(self, action: jax.Array) -> jax.Array:
    """n·δ of full actions (…, action_size), differentiable."""

  def sim_dt_from_action(self, u: jax.Array) -> jax.Array:
    """δ of a time action u ∈ [-1, 1]."""

  def action_from_sim_dt(self, sim_dt: jax.Array) -> jax.Array:
    """The time action u whose δ is ``sim_dt`` (inverse of ``sim_dt_from_action``)."""

  def random_action(self, key: jax.Array, shape) -> jax.Array:
    """Warm-up full actions (torques and, in the CTC modes, the time action)."""

  def time_action(self, x: jax.Array) -> jax.Array:
    """The time entry of a full action, or of a per-entry array such as a policy's mean."""

  def with_time_action(self, action: jax.Array, u: jax.Array) -> jax.Array:
    """``action`` with its time entry set to ``u``."""


@runtime_checkable
class LearnerEnv(Protocol):
  """``reset(key)`` and ``step(state, action)`` of one element (the learner vmaps them). The state
  they return carries: ``obs``; ``final_obs`` (s' before an auto-reset); ``reward``;
  ``terminal`` (no bootstrap); ``nonfinite`` (a blow-up, masked from the replay); ``done``;
  ``decision_dt`` (n·δ s of the decision just taken); ``blowups``; and ``last_episode`` with
  ``ret``, ``decisions``, ``seconds``, ``mean_decision_dt`` of the episode that just ended."""
  name: str
  config: Any  # a TimeConfig
  action_size: int
  observation_size: int

  def reset(self, key: jax.Array) -> Any:
    ...

  def step(self, state: Any, action: jax.Array) -> Any:
    ...

"""Per-environment time configuration (paper Table 3) and its validation.

Units: ``sim_dt`` is the physics timestep δ (seconds per frame); ``decision_dt`` is the time one
decision lasts, ``frame_skip * sim_dt``; ``episode_seconds`` is the physical duration H.
"""

from __future__ import annotations

import contextlib
import dataclasses
import importlib.util
import math

import jax
import jax.numpy as jnp

from envs import mjx_linesearch

MODES = ("mdp", "ctc", "constrained")
TIME_MAPS = ("log", "linear")
BACKENDS = ("jax", "warp")
LINESEARCH_LOOPS = ("auto", *mjx_linesearch.LOOPS)


@dataclasses.dataclass(frozen=True)
class EnvConfig:
  """Time settings of one CTC environment. Every field can be overridden in ``envs.make``."""

  mode: str = "constrained"
  """``mdp`` (fixed δ = sim_dt_ori, no time action), ``ctc`` or ``constrained`` (δ is the last action)."""
  sim_dt_ori: float = 0.002
  """Nominal physics timestep δ_ori of the Gymnasium task (s)."""
  sim_dt_min: float = 0.00064
  """Smallest physics timestep the policy may pick (s)."""
  sim_dt_max: float = 0.0064
  """Largest physics timestep the policy may pick (s)."""
  frame_skip: int = 4
  """Physics frames per decision, n (static)."""
  episode_seconds: float = 8.0
  """Physical duration H after which an episode is truncated (s)."""
  target_decision_dt: float = 0.008
  """Target average decision time Δ for the constrained mode (s of decision time, n·δ)."""
  physics: str = "exact"
  """Physics profile name (see ``envs.physics``)."""
  backend: str = "jax"
  """MJX implementation: ``jax`` (MJX in JAX, float32 or float64) or ``warp`` (MuJoCo Warp kernels
  behind MJX's API, float32 only; needs the optional warp-lang, ``pip install -e ".[warp]"``)."""
  linesearch: str = "auto"
  """``jax`` only: how MJX's solver loops over its line search (``envs.mjx_linesearch``). ``scan``:
  MJX's own, every ``ls_iterations`` step computed; ``while``: the same steps, ending once the
  batch has converged (the same result); ``while_active``: as ``while``, counting the elements
  whose Newton loop has finished as converged (their results are dropped; the same result);
  ``closed_form``: no loop, the exact minimizer of the cost along the search direction (within the
  zoom search's tolerance of its result, so not bitwise equal). ``auto``: per platform
  (``mjx_linesearch.AUTO_ON``: ``while_active`` on a CPU, ``closed_form`` on a GPU or TPU);
  ``envs.make`` resolves it."""
  max_worlds: int = 1024
  """``warp`` only: the most elements stepped in one ``vmap``. MuJoCo Warp keeps one contact list
  for all worlds, sized by this; a larger batch overflows it, and every element of that decision
  is then reset as a blow-up (``EnvState.nonfinite``). ``jax`` sizes its contact lists per element."""
  time_map: str = "log"
  """Time action u ∈ [-1, 1] -> δ. ``log``: log-scale, centred so u = 0 gives Δ/n (the untrained
  policy takes decisions of Δ), u = ±1 gives δ_max / δ_min; warm-up draws δ uniformly around Δ/n.
  ``linear``: the paper's affine map (u = 0 gives (δ_min + δ_max)/2), warm-up draws u uniformly."""

  @property
  def physics_label(self) -> str:
    """e.g. ``exact physics, while_active line search`` (the loop is MJX's JAX backend's only)."""
    label = f"{self.physics} physics"
    return label + f", {self.linesearch} line search" if self.backend == "jax" else label

  def physics_precision(self) -> contextlib.AbstractContextManager:
    """The context to trace the physics in: float32 (or float64) matrix products on every platform,
    where JAX's default lets NVIDIA GPUs round their inputs to TensorFloat-32, far from Gymnasium's
    physics (the networks keep JAX's default)."""
    return jax.default_matmul_precision("highest")

  @property
  def learns_dt(self) -> bool:
    return self.mode != "mdp"

  @property
  def decision_dt_ori(self) -> float:
    """Nominal decision time Δ_ref = n·δ_ori (s); the discount is γ^(decision_dt / Δ_ref)."""
    return self.frame_skip * self.sim_dt_ori

  @property
  def decision_dt_min(self) -> float:
    return self.frame_skip * self.sim_dt_min

  @property
  def decision_dt_max(self) -> float:
    return self.frame_skip * self.sim_dt_max

  @property
  def nominal_decisions(self) -> int:
    """Decisions per full-length episode at δ_ori (1000 for all three tasks)."""
    return int(round(self.episode_seconds / self.decision_dt_ori))

  @property
  def max_decisions(self) -> int:
    """Static bound on decisions per episode: ceil(H / the shortest decision) + 1."""
    shortest = self.decision_dt_min if self.learns_dt else self.decision_dt_ori
    return int(math.ceil(self.episode_seconds / shortest)) + 1

  @property
  def time_slack(self) -> float:
    """An episode is truncated once its physical time is within this of H.

    Half the shortest decision: robust to float32 round-off in the running time (1000 sums of
    0.008 s drift by ~1e-5 s) while never cutting an episode a whole decision short.
    """
    return 0.5 * self.decision_dt_min

  def time_limit_reached(self, episode_seconds):
    """Truncation rule: the episode's physical time has reached H (within ``time_slack``)."""
    return episode_seconds >= self.episode_seconds - self.time_slack

  def validate(self) -> "EnvConfig":
    """Raises ValueError with a plain message for settings that cannot work; returns self."""
    if self.mode not in MODES:
      raise ValueError(f"unknown mode {self.mode!r}; expected one of {', '.join(MODES)}")
    if not (isinstance(self.frame_skip, int) and self.frame_skip >= 1):
      raise ValueError(f"frame_skip must be a positive integer, got {self.frame_skip!r}")
    for name in ("sim_dt_ori", "sim_dt_min", "sim_dt_max", "episode_seconds", "target_decision_dt"):
      value = getattr(self, name)
      if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be a positive number of seconds, got {value!r}")
    if self.time_map not in TIME_MAPS:
      raise ValueError(f"unknown time_map {self.time_map!r}; expected one of {', '.join(TIME_MAPS)}")
    if self.backend not in BACKENDS:
      raise ValueError(f"unknown backend {self.backend!r}; expected one of {', '.join(BACKENDS)}")
    if self.linesearch not in LINESEARCH_LOOPS:
      raise ValueError(f"unknown linesearch {self.linesearch!r}; expected one of {', '.join(LINESEARCH_LOOPS)}")
    if not (isinstance(self.max_worlds, int) and self.max_worlds >= 1):
      raise ValueError(f"max_worlds must be a positive integer, got {self.max_worlds!r}")
    if self.backend == "warp":
      if importlib.util.find_spec("warp") is None:
        raise ValueError("backend 'warp' needs the optional warp-lang package: pip install -e '.[warp]'")
      if jax.config.jax_enable_x64:
        raise ValueError("backend 'warp' runs in float32 only; unset JAX_ENABLE_X64 or use backend 'jax'")
    if self.sim_dt_min > self.sim_dt_max:
      raise ValueError(
          f"timestep bounds are reversed: sim_dt_min={self.sim_dt_min} > sim_dt_max={self.sim_dt_max}")
    longest = self.decision_dt_max if self.learns_dt else self.decision_dt_ori
    if self.episode_seconds < longest:
      raise ValueError(f"episode_seconds={self.episode_seconds:g} s is shorter than one decision "
                       f"(up to {longest:g} s); give at least {longest:g} s")
    if self.learns_dt:
      lo, hi = self.decision_dt_min, self.decision_dt_max
      if not lo <= self.target_decision_dt <= hi:
        raise ValueError(
            f"target_decision_dt={self.target_decision_dt} s cannot be reached: decisions last "
            f"between frame_skip*sim_dt_min={lo:g} s and frame_skip*sim_dt_max={hi:g} s")
    return self

  @property
  def sim_dt_centre(self) -> float:
    """δ at u = 0 under the log map: the target's physics timestep Δ/n."""
    return self.target_decision_dt / self.frame_skip

  def sim_dt_from_action(self, u):
    """The time action u ∈ [-1, 1] (clipped) -> physics timestep δ ∈ [sim_dt_min, sim_dt_max]."""
    u = jnp.clip(u, -1.0, 1.0)
    if self.time_map == "linear":
      return self.sim_dt_min + 0.5 * (u + 1.0) * (self.sim_dt_max - self.sim_dt_min)
    # Piecewise log-linear through (−1, δ_min), (0, Δ/n), (1, δ_max): equal steps in u are equal
    # ratios of δ, and the kink at 0 vanishes when Δ/n is the geometric mean of the bounds.
    centre = self.sim_dt_centre
    up, down = math.log(self.sim_dt_max / centre), math.log(centre / self.sim_dt_min)
    return centre * jnp.exp(u * jnp.where(u >= 0, up, down))

  def action_from_sim_dt(self, sim_dt):
    """Inverse of ``sim_dt_from_action`` (δ clipped to the bounds)."""
    sim_dt = jnp.clip(sim_dt, self.sim_dt_min, self.sim_dt_max)
    if self.time_map == "linear":
      return 2.0 * (sim_dt - self.sim_dt_min) / max(self.sim_dt_max - self.sim_dt_min, 1e-30) - 1.0
    centre = self.sim_dt_centre
    up, down = math.log(self.sim_dt_max / centre), math.log(centre / self.sim_dt_min)
    log_ratio = jnp.log(sim_dt / centre)
    return jnp.where(log_ratio >= 0, log_ratio / max(up, 1e-30), log_ratio / max(down, 1e-30))

  def decision_dt(self, action):
    """n·δ (s) of a batch of full actions (the time action is the last entry); n·δ_ori in mdp."""
    if not self.learns_dt:
      return jnp.full(jnp.shape(action)[:-1], self.decision_dt_ori, jnp.float32)
    return self.frame_skip * self.sim_dt_from_action(self.time_action(action))

  def random_action(self, key, shape):
    """Warm-up actions of ``shape`` (…, action_size): uniform torques, and in the CTC modes the
    time action of ``random_time_action`` in the last entry."""
    if not self.learns_dt:
      return jax.random.uniform(key, shape, minval=-1.0, maxval=1.0)
    key_torque, key_time = jax.random.split(key)
    torques = jax.random.uniform(key_torque, (*shape[:-1], shape[-1] - 1), minval=-1.0, maxval=1.0)
    time = self.random_time_action(key_time, (*shape[:-1], 1))
    return jnp.concatenate([torques, time.astype(torques.dtype)], axis=-1)

  def time_action(self, x):
    """The time entry of a full action (or of any per-action-entry array, e.g. a policy mean)."""
    return x[..., -1]

  def with_time_action(self, action, u):
    """``action`` with its time entry replaced by ``u``."""
    return action.at[..., -1].set(u)

  def random_time_action(self, key, shape):
    """Warm-up time actions. ``log``: δ uniform on the widest interval centred on Δ/n inside the
    bounds, so warm-up decisions average Δ; ``linear``: u uniform on [-1, 1] (the paper's)."""
    if self.time_map == "linear":
      return jax.random.uniform(key, shape, minval=-1.0, maxval=1.0)
    centre = self.sim_dt_centre
    half = min(centre - self.sim_dt_min, self.sim_dt_max - centre)
    return self.action_from_sim_dt(
        jax.random.uniform(key, shape, minval=centre - half, maxval=centre + half))

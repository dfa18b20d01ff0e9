"""MJX ports of Gymnasium's Hopper-v5, Walker2d-v5 and Ant-v5 with a per-element physics timestep.

    env = envs.make("hopper", mode="constrained")
    state = jax.jit(jax.vmap(env.reset))(jax.random.split(key, 1024))
    state = jax.jit(jax.vmap(env.step))(state, actions)   # actions[:, -1] picks each δ
"""

from __future__ import annotations

import contextlib
import dataclasses
import importlib.util
import io
import math

if importlib.util.find_spec("warp") is None:
  # Without the optional warp-lang, mujoco.mjx prints two "Failed to import warp" lines on import;
  # the JAX backend we use does not need it.
  with contextlib.redirect_stdout(io.StringIO()):
    import mujoco.mjx  # noqa: F401
else:
  # The optional warp-lang (backend "warp"): no banner, and no line per compiled kernel module
  # (warnings, such as a contact-list overflow, still print).
  import warp

  warp.config.log_level = warp.LOG_WARNING

import jax

from envs import mjx_linesearch
from envs.ant import Ant
from envs.config import MODES, EnvConfig
from envs.ctc import CTCEnv
from envs.hopper import Hopper
from envs.state import EnvState, EpisodeStats
from envs.walker2d import Walker2d

TASKS = {task.name: task for task in (Hopper, Walker2d, Ant)}
ENV_NAMES = tuple(TASKS)


def default_config(name: str) -> EnvConfig:
  """Table 3's settings for ``name`` (Ant with Δ = 0.05 s)."""
  if name not in TASKS:
    raise ValueError(f"unknown environment {name!r}; known: {', '.join(TASKS)}")
  return TASKS[name].default_config


def make_config(name: str, decisions_per_episode: float | None = None, **overrides) -> EnvConfig:
  """Table 3's settings with ``overrides`` applied, validated (raises ValueError).

  ``decisions_per_episode`` = D, a decision budget per full episode, sets Δ = H / D (instead of
  ``target_decision_dt``); ``linesearch="auto"`` is resolved for ``jax.default_backend()``."""
  base = default_config(name)
  fields = {f.name for f in dataclasses.fields(EnvConfig)}
  unknown = sorted(set(overrides) - fields)
  if unknown:
    raise ValueError(f"unknown option(s) {', '.join(unknown)}; known: {', '.join(sorted(fields))}")
  if decisions_per_episode is not None:
    if overrides.get("target_decision_dt") is not None:
      raise ValueError("give target_decision_dt or decisions_per_episode, not both")
    if not (math.isfinite(decisions_per_episode) and decisions_per_episode > 0):
      raise ValueError(f"decisions_per_episode must be > 0, got {decisions_per_episode}")
    seconds = overrides.get("episode_seconds") or base.episode_seconds
    overrides["target_decision_dt"] = seconds / decisions_per_episode
  config = dataclasses.replace(base, **overrides).validate()
  return dataclasses.replace(config, linesearch=mjx_linesearch.resolve(config.linesearch,
                                                                       jax.default_backend()))


def make(name: str, mode: str = "constrained", decisions_per_episode: float | None = None,
         **overrides) -> CTCEnv:
  """The CTC environment ``name`` in ``mode`` (``mdp``, ``ctc`` or ``constrained``).

  Every field of ``EnvConfig`` can be overridden (``sim_dt_min=...``, ``physics="exact"``, ...).
  Bad settings raise ValueError here, before anything is compiled.
  """
  config = make_config(name, decisions_per_episode, mode=mode, **overrides)
  return CTCEnv(TASKS[name](config.physics, config.backend, config.max_worlds), config)


__all__ = ["CTCEnv", "ENV_NAMES", "EnvConfig", "EnvState", "EpisodeStats", "MODES", "TASKS", "make",
           "make_config", "default_config"]

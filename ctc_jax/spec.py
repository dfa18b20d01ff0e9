"""``EnvSpec``: what the learner knows of its env and mode, resolved once per run from the config
and the env (``EnvSpec.of``): the sizes, the time interface (the action layout, δ, Δ, n), whether
λ is on, α's target entropy, the policy's action distribution and the env chunk of the training
and of the evaluation batch. The
learner's pieces take the spec, not the env's config, and ask nothing of the env again."""

from __future__ import annotations

import dataclasses
from typing import Any, Optional

from ctc_jax import context as context_lib
from ctc_jax.sac.config import TrainConfig
from ctc_jax.sac.distributions import ActionDistribution
from ctc_jax.sharding import Placement


@dataclasses.dataclass(frozen=True)
class EnvSpec:
  name: str
  observation_size: int  # what the networks see: the env's, + 1 for Δ under contextual Δ
  action_size: int
  time: Any  # the env's TimeConfig (ctc_jax/env_api.py): the time action, δ, Δ, n
  constrained: bool  # λ on
  target_entropy: float
  dist: ActionDistribution  # the policy's distribution over full actions
  env_chunk: int  # envs per vmapped step of the training batch (0: all at once)
  eval_env_chunk: int  # the same for the evaluation batch
  context: Optional[context_lib.Context] = None  # contextual Δ (ctc_jax/context.py), else None

  @property
  def target(self) -> Optional[float]:
    """Δ where λ holds it, else None."""
    return self.time.target_decision_dt if self.constrained else None

  @classmethod
  def of(cls, config: TrainConfig, env, placement: Optional[Placement] = None) -> "EnvSpec":
    """The spec of ``env`` under ``config`` on ``placement``'s devices; ValueError where λ is
    asked of an env without a time action, or could never be satisfied."""
    placement = placement or Placement()
    time = env.config
    constrained = config.dual.lambda_on(time)
    held = (1 + config.dual.dual_margin) * time.target_decision_dt
    if constrained and held > time.decision_dt_max * (1 + 1e-9):
      raise ValueError(
          f"the dual holds (1 + dual_margin)*target_decision_dt = {held:g} s, longer than the longest "
          f"decision frame_skip*sim_dt_max = {time.decision_dt_max:g} s: its error could never "
          f"reach 0; lower target_decision_dt to at most "
          f"{time.decision_dt_max / (1 + config.dual.dual_margin):g} s or dual_margin")
    context = context_lib.of(config.dual.target_decision_dt_range, config.dual.dual_bins)
    if context is not None:
      if not constrained:
        raise ValueError("target_decision_dt_range needs λ: the constrained mode")
      lo, hi = time.decision_dt_min, time.decision_dt_max / (1 + config.dual.dual_margin)
      if not (lo * (1 - 1e-9) <= context.lo and context.hi <= hi * (1 + 1e-9)):
        raise ValueError(f"target_decision_dt_range {context.lo:g} {context.hi:g} s must lie within "
                         f"[{lo:g}, {hi:g}] s: from the shortest decision frame_skip*sim_dt_min to the "
                         "longest over (1 + dual_margin)")
    chunk = lambda batch: config.impl.resolved_env_chunk(
        batch, placement.devices[0].platform, placement.num_devices, time.backend,
        getattr(env, "cpu_env_chunk", 16))
    return cls(name=env.name, observation_size=env.observation_size + (context is not None),
               action_size=env.action_size,
               time=time, constrained=constrained,
               target_entropy=config.sac.resolved_target_entropy(env.action_size, time.learns_dt),
               dist=ActionDistribution.of(config.sac.time_distribution, time),
               env_chunk=chunk(config.num_envs), eval_env_chunk=chunk(config.eval_envs), context=context)

  def observe(self, obs, target=None):
    """What the networks see of env observations ``obs``: themselves, or under contextual Δ with
    the Δ (s) of ``target`` appended (ValueError without one)."""
    if self.context is None:
      return obs
    if target is None:
      raise ValueError("this policy was trained for a range of Δ (target_decision_dt_range): "
                       "give the target mean decision time Δ it should hold")
    return self.context.observe(obs, target)

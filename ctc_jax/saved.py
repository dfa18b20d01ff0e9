"""A ``train.py`` run directory, loaded for use: its env, its TrainConfig and the deployed policy
(``policy.msgpack``, rewritten after each evaluation), and the action that policy takes.

    run = saved.load("runs/hopper-constrained-s0-...")
    act = jax.jit(run.act)                       # seed 0; run.act(obs, episode, seed=i) for seed i
                                                 # (target=Δ for a --target-decision-dt-range run)
    state = run.env.reset(key)
    state = run.env.step(state, act(state.obs, state.episode))

``act`` is the action of the run's evaluations: normalised observation, tanh-mean torques, the
time rule (``eval_time_action``) and, in the constrained mode, the budget guard, which reads the
episode's running totals (``EpisodeStats``: an ``EnvState.episode``, or kept by the caller when the
env is another simulator's).
"""

from __future__ import annotations

import dataclasses
import json
import pathlib
from typing import Any

import flax.serialization
import jax
import numpy as np

import envs
from ctc_jax import normalizer as obs_norm
from ctc_jax.sac.config import TrainConfig, json_fields
from ctc_jax.run.logger import CONFIG_FILE
from ctc_jax.policy import make_policy
from ctc_jax.spec import EnvSpec

POLICY_FILE = "policy.msgpack"
"""The deployed policy (``{"normalizer", "actor_params"}``, seeds stacked on a leading axis when
there are several), rewritten after every evaluation and at the end of a run whose final state
has none (no evaluations, or the last one cut by Ctrl-C or a timeout); the run's last event names
its decision count (``policy_env_steps``)."""


def card_label(device_kind: str) -> str:
  """The machine in a results file's name: ``gpu_h100`` from 'NVIDIA H100 80GB HBM3', ``cpu``
  from 'cpu'."""
  kind = device_kind.lower()
  for name in ("h200", "h100", "a100", "l4", "a10g"):
    if name in kind:
      return f"gpu_{name}"
  return "cpu" if kind == "cpu" else "gpu_" + "".join(c for c in kind if c.isalnum())[:12]


def load_policy(path: str | pathlib.Path) -> dict:
  """``{"normalizer": NormalizerState, "actor_params": ...}`` from a saved policy file."""
  raw = flax.serialization.msgpack_restore(pathlib.Path(path).read_bytes())
  return {"normalizer": obs_norm.NormalizerState(**raw["normalizer"]), "actor_params": raw["actor_params"]}


def with_seed_axis(policy, num_seeds: int):
  """``policy`` with seeds on a leading axis: a one-seed run's gets one of length 1 (a vmapped
  run saves its seeds stacked already)."""
  return jax.tree.map(lambda x: np.asarray(x)[None], policy) if num_seeds == 1 else policy


def policy_action(config: TrainConfig, env, policy: dict, obs: jax.Array, episode, target=None) -> jax.Array:
  """The deployed action of one seed's ``policy`` at ``obs`` (the env's full action: torques, then
  the time action in the CTC modes); ``target``: the Δ (s) to hold, for a policy trained under
  contextual Δ (``--target-decision-dt-range``; required there)."""
  return make_policy(config, EnvSpec.of(config, env))(policy, obs, episode, target=target)[0]


@dataclasses.dataclass(frozen=True)
class SavedRun:
  run_dir: pathlib.Path
  record: dict[str, Any]  # config.json
  env: Any  # the env the run trained in (envs.make with its EnvConfig)
  config: TrainConfig
  policy: dict  # seeds stacked on a leading axis (one seed: length 1)

  @property
  def card(self) -> str:
    """The machine it trained on (``card_label``; ``cpu`` for a CPU run)."""
    derived = self.record["derived"]
    return "cpu" if derived["backend"] == "cpu" else card_label(derived["device_kind"])

  @property
  def num_seeds(self) -> int:
    return int(np.shape(self.policy["normalizer"].count)[0])

  def seed_policy(self, seed: int = 0) -> dict:
    if not 0 <= seed < self.num_seeds:
      raise ValueError(f"seed index {seed} out of range: the run has {self.num_seeds} seed(s)")
    return jax.tree.map(lambda x: x[seed], self.policy)

  def act(self, obs: jax.Array, episode, seed: int = 0, target=None) -> jax.Array:
    """The deployed action of seed index ``seed`` (``policy_action``; ``target``: Δ at run time)."""
    return policy_action(self.config, self.env, self.seed_policy(seed), obs, episode, target)


def load(run_dir: str | pathlib.Path, env=None) -> SavedRun:
  """The run in ``run_dir``, acting in ``env`` (default: the run's own, ``envs.make`` with the
  EnvConfig of its config.json); ValueError where it is not a run or holds no policy yet."""
  run_dir = pathlib.Path(run_dir)
  if not (run_dir / CONFIG_FILE).exists():
    raise ValueError(f"{run_dir} is not a train.py run directory (no {CONFIG_FILE})")
  record = json.loads((run_dir / CONFIG_FILE).read_text())
  path = run_dir / POLICY_FILE
  if not path.exists():
    raise ValueError(f"{run_dir} has no {POLICY_FILE} yet (written after each evaluation and at the "
                     "end of a run)")
  policy = with_seed_axis(load_policy(path), record["derived"].get("num_seeds", 1))
  if env is None:  # the run's own env; fields of EnvConfig it no longer has are dropped
    env = envs.make(record["env"], **json_fields(envs.EnvConfig, record["env_config"]))
  return SavedRun(run_dir, record, env, TrainConfig.from_json(record["train"]), policy)

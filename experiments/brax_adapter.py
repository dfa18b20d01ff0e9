"""Our batched CTC environments behind Brax's ``Env`` interface, for running Brax's own trainers.

    import brax_adapter
    print(brax_adapter.restore_device_put_replicated())     # Brax 0.14.2 on jax >= 0.10
    env = brax_adapter.BraxEnv(envs.make("hopper", mode="mdp"))
    brax.training.agents.sac.train.train(env, wrap_env_fn=brax_adapter.no_wrap, ...)

``BraxEnv`` is already batched: ``reset(keys)`` takes keys of shape (batch, 2) and returns a
``brax.envs.base.State`` whose leaves lead with the batch axis; ``step`` vmaps our ``env.step``.
Our env resets itself when an episode ends (terminal or physical-time truncation), so Brax's own
training wrappers (EpisodeWrapper + AutoResetWrapper + VmapWrapper) are not wanted: pass
``wrap_env_fn=no_wrap`` (Brax 0.14.2's ``wrap_env=False`` leaves a local ``rng`` unbound in SAC's
``train`` and fails with UnboundLocalError; an identity ``wrap_env_fn`` keeps ``wrap_env=True``
and changes nothing else). The Brax ``State`` then carries, with Brax's meanings:

  obs          the observation the policy acts on next (after an auto-reset: the new episode's)
  reward       our per-decision reward (r_ori·δ/δ_ori; r_ori in ``mdp`` mode)
  done         1.0 where the decision ended an episode (terminal or truncation), else 0.0
  info         ``truncation`` (1.0 where the episode hit the time limit H) and ``steps``
               (decisions of the episode so far; of the finished episode where ``done``), the
               two fields Brax's trainers and ``EvalWrapper`` read
  pipeline_state  our whole batched ``EnvState`` (Brax never looks inside)

These are the semantics of Brax's own AutoResetWrapper (``next_observation`` of a done
transition is the reset observation, truncated transitions are masked out of the critic loss by
``truncation``), not ours (we store the true s' and bootstrap truncations); they change what is
learned, not the work done per step.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import Env, State


def restore_device_put_replicated() -> str:
  """Puts back ``jax.device_put_replicated`` (removed from jax's namespace in jax 0.10), which
  Brax 0.14.2's SAC/PPO ``_init_training_state`` and ``brax.training.pmap`` still call.

  Returns a one-line description of what was changed (nothing, when jax still has it).
  """
  if hasattr(jax, "device_put_replicated"):
    return f"nothing changed: jax {jax.__version__} still has jax.device_put_replicated"
  try:
    from jax._src.api import device_put_replicated as impl
    source = "jax._src.api.device_put_replicated (jax's own implementation, still shipped)"
  except ImportError:
    def impl(x, devices):
      """Stacks ``len(devices)`` copies of every leaf along a new axis 0, one slice per device."""
      devices = list(devices)
      sharding = jax.sharding.NamedSharding(jax.sharding.Mesh(np.array(devices), ("d",)),
                                            jax.sharding.PartitionSpec("d"))

      def put(leaf):
        leaf = jnp.asarray(leaf)
        stacked = jnp.broadcast_to(leaf[None], (len(devices),) + leaf.shape)
        return jax.device_put(stacked, sharding)
      return jax.tree.map(put, x)
    source = "a reimplementation (jax.device_put of the leaf stacked over devices)"
  jax.device_put_replicated = impl
  return (f"set jax.device_put_replicated = {source}, in this process only: jax {jax.__version__} "
          "removed it and brax.training.agents.sac.train._init_training_state calls it")


def no_wrap(env, **unused_wrapper_kwargs):
  """Identity ``wrap_env_fn`` for Brax's trainers (our env batches, time-limits and resets itself)."""
  del unused_wrapper_kwargs
  return env


class BraxEnv(Env):
  """A batched Brax ``Env`` over one of our ``CTCEnv``s (any mode; the action is the full
  action vector, so in the CTC modes its last entry is the time action)."""

  def __init__(self, env):
    self._env = env

  @property
  def ctc_env(self):
    return self._env

  @property
  def observation_size(self) -> int:
    return self._env.observation_size

  @property
  def action_size(self) -> int:
    return self._env.action_size

  @property
  def backend(self) -> str:
    return "mjx"

  def _state(self, s, info) -> State:
    f32 = lambda x: jnp.asarray(x).astype(jnp.float32)
    steps = jnp.where(s.done, s.last_episode.decisions, s.episode.decisions)
    # Fresh dicts every call: Brax's EvalWrapper writes into state.metrics / state.info.
    return State(pipeline_state=s, obs=f32(s.obs), reward=f32(s.reward), done=f32(s.done),
                 metrics={}, info={**info, "truncation": f32(s.truncation), "steps": f32(steps)})

  def reset(self, rng: jax.Array) -> State:
    s = jax.vmap(self._env.reset)(rng)
    return self._state(s, {})

  def step(self, state: State, action: jax.Array) -> State:
    s = jax.vmap(self._env.step)(state.pipeline_state, action)
    return self._state(s, state.info)


class NullEnv(Env):
  """A batched env with no physics (zero observations, never done), of a given size.

  Brax's trainers always build and run an ``Evaluator``; handing them this as ``eval_env`` keeps
  evaluation from compiling and running a second copy of the physics when only training
  throughput is measured (Brax excludes eval time from its ``training/sps`` anyway).
  """

  def __init__(self, observation_size: int, action_size: int):
    self._obs, self._act = observation_size, action_size

  @property
  def observation_size(self) -> int:
    return self._obs

  @property
  def action_size(self) -> int:
    return self._act

  @property
  def backend(self) -> str:
    return "none"

  def reset(self, rng: jax.Array) -> State:
    batch = rng.shape[:-1]
    zeros = jnp.zeros(batch, jnp.float32)
    return State(pipeline_state=None, obs=jnp.zeros(batch + (self._obs,), jnp.float32), reward=zeros,
                 done=zeros, metrics={}, info={"truncation": zeros, "steps": zeros})

  def step(self, state: State, action: jax.Array) -> State:
    zeros = jnp.zeros_like(state.reward)
    return state.replace(reward=zeros, done=zeros, metrics={},
                         info={**state.info, "truncation": zeros, "steps": state.info["steps"] + 1.0})

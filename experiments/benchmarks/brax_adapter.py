"""Brax's side of bench_train.py: our batched CTC environments behind Brax's ``Env`` interface, the
mapping of our settings onto Brax's SAC (``BRAX_MAPPING``) and its measurement (``measure_brax``).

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

import functools
import math
import time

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


BRAX_MAPPING = [
    "One Brax training_step = one actor_step (one decision from each of the N envs, action_repeat=1) "
    "followed by grad_updates_per_step SGD steps of batch_size transitions each = one iteration of "
    "our train_chunk (N decisions, then updates_per_step = G gradient steps of batch_size). So "
    "grad_updates_per_step = updates_per_step = G and UTD = G/N gradient steps per env step for both.",
    "One SGD step is the same set of updates in both: alpha (temperature), twin critics, actor, Polyak "
    "target update (ours: critic, actor, alpha; the dual update is static-skipped in mdp mode).",
    "Networks: Brax make_sac_networks(hidden_layer_sizes=(256, 256)), ReLU, tanh-normal policy, twin Q "
    "(n_critics=2), no layer norm; ours actor_hidden = critic_hidden = (256, 256), ReLU, tanh-Gaussian, "
    "twin Q. (Brax parameterises the policy scale by softplus, ours by a tanh-squashed log-std.)",
    "Optimisers: Adam 3e-4 for actor and critics (Brax's single learning_rate) and 3e-4 for log-alpha "
    "(hard-coded in Brax); discounting = gamma = 0.99; tau = 0.005; reward_scaling = 1.",
    "normalize_observations=True in both (running mean/std updated with every collected batch).",
    "Replay: same capacity in transitions (max_replay_size = buffer_size). Brax: one FIFO queue that "
    "jnp.rolls once full, sampling batch_size*G transitions once per training step; ours: one ring per "
    "env, G samples of batch_size per iteration. 'buffer_full' in the JSON says whether it had filled.",
    "Env: the same envs.make(env, mode='mdp') CTCEnv, vmapped over N, through BraxEnv "
    "(experiments/benchmarks/brax_adapter.py), with no Brax training wrappers because our env already handles the "
    "time limit and auto-resets: wrap_env=True with an identity wrap_env_fn (brax_adapter.no_wrap), since "
    "Brax 0.14.2's wrap_env=False path leaves its `rng` unbound (UnboundLocalError in sac/train.py). "
    "Brax semantics apply (discount = 1 - done, truncation masked out of its critic "
    "loss, next_observation after auto-reset); that changes what is learned, not the work per step.",
    "Evaluation: Brax always runs its Evaluator after each epoch; it gets eval_env = NullEnv (no "
    "physics), num_eval_envs=1, episode_length=1 (with no wrappers, episode_length is used only by "
    "the evaluator), so eval neither compiles a second physics nor costs time; Brax's training/sps "
    "excludes eval time anyway.",
    "Prefill: Brax min_replay_size = batch_size (ceil(batch_size/N) policy steps, untimed, before epoch "
    "1). Ours: the collect-only timing fills the replay before the training timing.",
    "Devices: one device for both (max_devices_per_host=1: Brax pmaps over 1 device; ours "
    "make_train(..., devices=[jax.devices()[0]])).",
    "Donation: Brax donates its state to the pmapped epoch; ours is jitted with donate_argnums=0 "
    "(--no-donate to turn it off; train.py donates its chunk's state too).",
    "Actions: Brax samples its policy from the first step; ours samples uniformly during collect-only "
    "(the policy forward is computed anyway: jnp.where picks) and from the policy during training.",
    "Timing: Brax's per-epoch training/sps (wall time of the pmapped epoch incl. block_until_ready, "
    "eval excluded) over epochs 2..1+T, epoch 1 (compile) dropped; ours: an AOT-compiled chunk, first "
    "execution dropped, then >= --min-seconds of calls. Brax gradient steps/s = env steps/s * G / N.",
]


def measure_brax(env, n: int, s, timed_epochs: int) -> dict:
  """Brax's SAC on ``env`` (an mdp-mode CTCEnv) for the same work as ours, ``s`` being
  bench_timing.Settings: env and gradient steps/s over its steady-state epochs."""
  from brax.training.agents.sac import networks as sac_networks
  from brax.training.agents.sac import train as sac_train

  g = s.updates(n)
  epochs = 1 + max(1, min(timed_epochs, s.brax_max_epochs))
  min_replay = s.brax_min_replay if s.brax_min_replay is not None else s.batch_size
  prefill_steps = -(-min_replay // n)
  num_timesteps = (prefill_steps + epochs * s.iters) * n
  records = []

  def progress(step, metrics):
    rec = {"t": time.perf_counter(), "step": int(step)}
    for k in ("training/sps", "training/walltime", "training/critic_loss"):
      if k in metrics:
        rec[k] = float(metrics[k])
    records.append(rec)

  t0 = time.perf_counter()
  sac_train.train(
      environment=BraxEnv(env), num_timesteps=num_timesteps, episode_length=1,
      wrap_env=True, wrap_env_fn=no_wrap, action_repeat=1, num_envs=n, num_eval_envs=1,
      learning_rate=s.learning_rate, discounting=s.gamma, seed=s.seed, batch_size=s.batch_size,
      num_evals=epochs + 1, normalize_observations=True, max_devices_per_host=1, reward_scaling=1.0,
      tau=s.tau, min_replay_size=min_replay, max_replay_size=s.buffer_size, grad_updates_per_step=g,
      network_factory=functools.partial(sac_networks.make_sac_networks, hidden_layer_sizes=s.hidden),
      progress_fn=progress, eval_env=NullEnv(env.observation_size, env.action_size))
  total_s = time.perf_counter() - t0

  sps = [r["training/sps"] for r in records if "training/sps" in r]
  if len(sps) != epochs:
    raise RuntimeError(f"expected {epochs} epochs from progress_fn, got {len(sps)}")
  steps_per_epoch = s.iters * n
  epoch_s = [steps_per_epoch / v for v in sps]
  steady_s = sum(epoch_s[1:])
  env_sps = steps_per_epoch * (epochs - 1) / steady_s
  critic_loss = [r.get("training/critic_loss") for r in records if "training/sps" in r][-1]
  best_sps = steps_per_epoch / min(epoch_s[1:])
  return dict(env_steps_per_s=env_sps, env_steps_per_s_best=best_sps, grad_steps_per_s=env_sps * g / n,
              grad_steps_per_s_best=best_sps * g / n, seconds=steady_s,
              epochs_timed=epochs - 1, epoch_seconds=epoch_s, first_epoch_s=epoch_s[0],
              total_wall_s=total_s, num_timesteps=num_timesteps, min_replay_size=min_replay,
              buffer_full=num_timesteps > s.buffer_size, critic_loss=critic_loss,
              finite=critic_loss is not None and math.isfinite(critic_loss))

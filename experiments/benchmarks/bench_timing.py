"""Our trainer's side of bench_train.py: the benchmark's settings, the timing loop, and the two
measurements of our own code (the env alone, and ``train_chunk`` collecting then training). See
bench_train.py's docstring for what each measurement is."""

from __future__ import annotations

import dataclasses
import math
import time

import jax
import jax.numpy as jnp

from ctc_jax import TrainConfig, make_train
from ctc_jax.run.pacing import timed

LEARNING_STARTS_NEVER = 2**30  # learning_starts of the compiled chunk; see bench_train's docstring


@dataclasses.dataclass(frozen=True)
class Settings:
  batch_size: int
  utd: float
  updates_per_step: int | None  # fixed G for every N (overrides utd)
  buffer_size: int
  iters: int  # iterations (decisions per env) per timed call / Brax epoch
  min_seconds: float
  max_calls: int
  brax_max_epochs: int
  brax_min_replay: int | None  # None: batch_size
  hidden: tuple[int, ...] = (256, 256)
  learning_rate: float = 3e-4
  gamma: float = 0.99
  tau: float = 0.005
  seed: int = 0
  donate: bool = True
  physics: str | None = None
  linesearch: str | None = None
  num_seeds: int = 1  # ours: seeds vmapped in one program, rates summed over them

  def updates(self, num_envs: int) -> int:
    if self.updates_per_step:
      return int(self.updates_per_step)
    return max(1, int(round(self.utd * num_envs)))


def _block(tree):
  return jax.block_until_ready(tree)


def _time_calls(call, state, s: Settings, counters=lambda state: ()):
  """One untimed warm-up call, then calls until >= s.min_seconds (and >= 2 calls) are timed.

  Returns (state, elapsed seconds, per-call seconds, counters after warm-up, counters at the end).
  """
  state = _block(call(state))
  before = counters(state)
  per_call = []
  while True:
    state, seconds = timed(call, state)
    per_call.append(seconds)
    elapsed = sum(per_call)
    if (elapsed >= s.min_seconds and len(per_call) >= 2) or len(per_call) >= s.max_calls:
      return state, elapsed, per_call, before, counters(state)


def _rates(env_steps_per_call: int, grad_steps_per_call: int | None, elapsed: float, per_call: list) -> dict:
  """Mean rates over the timed window, and the rates of the fastest call (``*_best``: less
  sensitive to other jobs sharing the machine)."""
  calls = len(per_call)
  out = dict(env_steps_per_s=env_steps_per_call * calls / elapsed,
             env_steps_per_s_best=env_steps_per_call / min(per_call))
  if grad_steps_per_call is not None:
    out.update(grad_steps_per_s=grad_steps_per_call * calls / elapsed,
               grad_steps_per_s_best=grad_steps_per_call / min(per_call))
  out.update(seconds=elapsed, calls=calls, per_call_s=per_call)
  return out


def measure_ceiling(env, n: int, s: Settings) -> dict:
  act = env.action_size

  def run(state, key):
    def decision(state, key_t):
      action = jax.random.uniform(key_t, (n, act), minval=-1.0, maxval=1.0)
      return jax.vmap(env.step)(state, action), None
    return jax.lax.scan(decision, state, jax.random.split(key, s.iters))[0]

  key = jax.random.PRNGKey(s.seed)
  state = jax.jit(jax.vmap(env.reset))(jax.random.split(key, n))
  t0 = time.perf_counter()
  compiled = jax.jit(run, donate_argnums=(0,) if s.donate else ()).lower(state, key).compile()
  compile_s = time.perf_counter() - t0
  counter = [0]

  def call(state):
    counter[0] += 1
    return compiled(state, jax.random.fold_in(key, counter[0]))

  state, elapsed, per_call, _, _ = _time_calls(call, state, s)
  return dict(_rates(n * s.iters, None, elapsed, per_call), compile_s=compile_s,
              blowups=int(jnp.sum(state.blowups)))


def measure_ours(env, n: int, s: Settings, row: dict) -> int:
  """Sets row["collect"] (update skipped) and row["ours"] (training); returns the timed calls."""
  g = s.updates(n)
  config = TrainConfig.of(
      num_envs=n, total_env_steps=n * s.iters, iterations_per_chunk=s.iters, batch_size=s.batch_size,
      updates_per_step=g, buffer_size=s.buffer_size, learning_starts=LEARNING_STARTS_NEVER,
      actor_lr=s.learning_rate, critic_lr=s.learning_rate, alpha_lr=3e-4, gamma=s.gamma, tau=s.tau,
      actor_hidden=s.hidden, critic_hidden=s.hidden, normalize_observations=True, eval_envs=1,
      seed=s.seed)
  init, train_chunk, _ = make_train(config, env, devices=[jax.devices()[0]])
  seeds = s.num_seeds
  if seeds > 1:  # seeds vmapped; the batched prefill predicate then runs both branches, so the
    # collect-only phase is not timed (its numbers would include discarded gradient steps)
    init, train_chunk = jax.vmap(init), jax.vmap(train_chunk)
  key = jax.random.PRNGKey(s.seed)
  ts = _block(jax.jit(init)(jax.random.split(key, seeds) if seeds > 1 else key))
  t0 = time.perf_counter()
  compiled = jax.jit(train_chunk, donate_argnums=(0,) if s.donate else ()).lower(ts).compile()
  compile_s = time.perf_counter() - t0
  last = {}

  def call(ts):
    ts, metrics = compiled(ts)
    last["metrics"] = metrics
    return ts

  def time_phase(ts):
    counters = lambda ts: (int(jnp.sum(ts.env_steps)), int(jnp.sum(ts.grad_steps)))
    ts, elapsed, per_call, (env0, grad0), (env1, grad1) = _time_calls(call, ts, s, counters)
    calls = len(per_call)
    if (env1 - env0) % calls or (grad1 - grad0) % calls:
      raise RuntimeError(f"uneven steps over {calls} calls: {env1 - env0} env, {grad1 - grad0} grad")
    return ts, dict(_rates((env1 - env0) // calls, (grad1 - grad0) // calls, elapsed, per_call),
                    compile_s=compile_s)

  if seeds == 1:
    ts, row["collect"] = time_phase(ts)
    if row["collect"]["grad_steps_per_s"] != 0:
      raise RuntimeError("collect-only timing did gradient steps (learning_starts not respected)")
  collected_iters = int(jnp.max(ts.iteration))
  ts = ts.replace(env_steps=ts.env_steps + jnp.int32(LEARNING_STARTS_NEVER))
  ts, train = time_phase(ts)
  if train["grad_steps_per_s"] <= 0:
    raise RuntimeError("training timing did no gradient steps")
  critic_loss = float(jnp.mean(last["metrics"]["critic_loss"]))
  train.update(critic_loss=critic_loss, finite=bool(math.isfinite(critic_loss)), num_seeds=seeds,
               buffer_full=int(jnp.max(ts.iteration)) > config.buffer_slots,
               buffer_full_before_training_timing=collected_iters > config.buffer_slots,
               blowups=int(jnp.sum(ts.env_state.blowups)))
  row["ours"] = train
  return train["calls"]

"""The host loop of a training run: compiled chunks in paced calls, logging, evaluation,
checkpoints, progress, Ctrl-C, a wall-clock budget. ``train.py`` builds a ``Setup`` from its
options and calls ``run``; ``experiments/paper/train_modes.py`` calls it once per mode.

With ``num_seeds`` > 1 the seeds train together: one ``jax.vmap`` over the train state, seed i
starting from ``PRNGKey(config.seed + i)`` (what a one-seed run with ``--seed`` config.seed + i
starts from), and every train and eval record is logged once per seed with its ``seed``."""

from __future__ import annotations

import dataclasses
import time
from concurrent.futures import ThreadPoolExecutor
from typing import Any, Optional

import flax.serialization
import jax
import jax.numpy as jnp
import numpy as np
from tqdm import tqdm

from ctc_jax.run import checkpoint
from ctc_jax.policy import deployed_policy
from ctc_jax.run.logger import RunLogger, time_to_returns, write_atomic
from ctc_jax.run.pacing import Interrupts, Pacer, call_boundary, process_seconds, timed
from ctc_jax.run import report
from ctc_jax.run.report import bar_text, mean
from ctc_jax.run.setup import Setup, resolved
from ctc_jax.saved import POLICY_FILE


@dataclasses.dataclass
class _Evaluation:
  """An evaluation in progress: the step and deployed policy it evaluates, its carry, the
  decisions done and the seconds its calls have taken; ``process_seconds``: when the policy was
  taken, the time a learning curve against wall clock puts it at (the evaluation runs after)."""
  env_steps: int
  policy: Any
  carry: Any
  process_seconds: float
  done: int = 0
  seconds: float = 0.0


def _first(x) -> int:
  """A counter every seed shares (iteration, env steps), as an int."""
  return int(np.asarray(x).reshape(-1)[0])


class Runner:
  """The host loop: compiled chunks, logging, evaluation, checkpoints, progress."""

  def __init__(self, setup: Setup):
    self.setup, self.config = setup, setup.config
    init, train_chunk, evaluation = setup.make_fns
    self.traces = 0

    def counted_chunk(state, num_iterations, first_iteration, chunk_length):
      self.traces += 1  # runs only while tracing: counts compilations of train_chunk
      return train_chunk(state, num_iterations, first_iteration, chunk_length)

    n = setup.num_seeds
    self.seeds = [self.config.seed + i for i in range(n)]
    keys = [jax.random.PRNGKey(seed) for seed in self.seeds]
    eval_keys = [jax.random.fold_in(key, 0xE7A1) for key in keys]
    many = lambda f, in_axes=0: jax.vmap(f, in_axes=in_axes) if n > 1 else f
    self.init_key = jnp.stack(keys) if n > 1 else keys[0]
    self.eval_key = jnp.stack(eval_keys) if n > 1 else eval_keys[0]
    self.init = jax.jit(many(init))
    # Donated, the replay is written in place; else every call first copies it (888 MB for Ant's
    # 1M transitions: 0.6-0.8 s per call on the 2-core CPU). What outlives a call is copied.
    self.chunk = jax.jit(many(counted_chunk, (0, None, None, None)),
                         donate_argnums=(0,) if setup.donate_state else ())
    self.evaluation = evaluation
    self.eval_start, self.eval_finish = jax.jit(many(evaluation.start)), jax.jit(many(evaluation.finish))
    self.eval_advance = jax.jit(many(evaluation.advance, (0, 0, None)))
    self.eval_done = jax.jit(lambda carry: jnp.all(many(evaluation.done)(carry)))
    self.chunk_length = jnp.int32(self.config.iterations_per_chunk)  # an argument: not in the program
    self.chunk_pacer = Pacer(setup.run.chunk_seconds, self.config.iterations_per_chunk)
    self.eval_pacer = Pacer(setup.run.chunk_seconds, evaluation.limit, first=16)
    self.ckpt = checkpoint.Checkpointer(setup.run_dir / "checkpoints",
                                        checkpoint.resolved_config(self.config, setup.env, n),
                                        keep=setup.run.keep_checkpoints)
    self.resume_step = self.ckpt.latest_step() if setup.resuming else None
    self.logger: Optional[RunLogger] = None  # opened by initial_state: a refused resume writes nothing
    self.last_eval: dict[str, float] = {}
    self.evals: list[tuple[int, float, Any]] = []  # (env steps, policy's process seconds, returns per seed)
    self.last_record: dict[str, float] = {}
    # λ on: every chunk's (env steps, its lowest seed's mean decision time), for the budget's verdict
    # (contextual Δ: its mean n·δ/Δ, against 1)
    self.target, self.held_name = (setup.spec.target, "decision_dt") if setup.spec.context is None \
        else (1.0, "decision_dt_ratio")
    self.chunk_decision_dt: list[tuple[int, float]] = []
    self.train_rate: Optional[float] = None  # the last training call's env steps/s, in the bar's unit
    self.pending: Optional[_Evaluation] = None  # the evaluation in progress
    self.out_of_time = False

  def log(self, kind: str, env_steps: int, metrics: dict) -> dict:
    """Logs ``metrics`` (one record, or one per seed); returns the record (the mean over seeds)."""
    if len(self.seeds) == 1:
      return self.logger.log(kind, env_steps, metrics)
    return self.logger.log_seeds(kind, env_steps, metrics, self.seeds)

  def _eval_key(self, env_steps: int) -> jax.Array:
    fold = lambda key: jax.random.fold_in(key, env_steps)
    return jax.vmap(fold)(self.eval_key) if len(self.seeds) > 1 else fold(self.eval_key)

  def _kept(self, tree):
    """``tree`` (arrays of the train state) as it must be to outlive the next chunk call: a copy
    when that call takes the state's buffers (``donate_state``)."""
    return jax.tree.map(jnp.copy, tree) if self.setup.donate_state else tree

  def save_policy(self, state=None, policy=None) -> None:
    """Writes the deployed policy of ``state`` (or ``policy`` itself) to ``POLICY_FILE``."""
    policy = deployed_policy(state) if policy is None else policy
    write_atomic(self.setup.run_dir / POLICY_FILE, flax.serialization.to_bytes(jax.device_get(policy)))

  def initial_state(self):
    """The initial state, or the restored one when resuming; then opens the run's logs (so a
    resume that no checkpoint can serve leaves the run directory as it was)."""
    state = self.init(self.init_key)
    if self.setup.resuming:
      state, self.resume_step = self.ckpt.restore_newest_readable(state)
    self.logger = RunLogger(self.setup.run_dir, resolved(self.setup), resume_step=self.resume_step)
    return state

  def compile(self, state) -> float:
    """Compiles the chunk and the evaluation ahead of the first call; returns the seconds. XLA
    compiles outside the GIL, so the chunk compiles while the evaluation is traced and compiled."""
    start = time.perf_counter()
    with ThreadPoolExecutor(2) as pool:
      chunk = pool.submit(self.chunk.lower(state, jnp.int32(1), jnp.int32(0), self.chunk_length).compile)
      if self.setup.eval_every_iterations:
        carry = self.eval_start(self.eval_key)
        advance = pool.submit(self.eval_advance.lower(deployed_policy(state), carry, jnp.int32(1)).compile)
        jax.block_until_ready(self.eval_finish(carry))
        self.eval_done(carry)
        self.eval_advance = advance.result()
      self.chunk = chunk.result()
    return time.perf_counter() - start

  def start_eval(self, state, env_steps: int, interrupts: Interrupts, bar) -> None:
    """Begins the evaluation of ``state``'s policy (after finishing the one in progress); its
    segments then run between training calls (``advance_eval``), so training goes on, and shows,
    while it runs."""
    self.finish_eval(interrupts, bar)
    start = time.perf_counter()
    self.pending = _Evaluation(env_steps, self._kept(deployed_policy(state)),
                               self.eval_start(self._eval_key(env_steps)), process_seconds())
    self.pending.seconds = time.perf_counter() - start

  def advance_eval(self, interrupts: Interrupts, bar) -> None:
    """One paced segment of the evaluation in progress, if any; logs it (and saves its policy)
    once every episode has ended. Abandoned, and logged so, if Ctrl-C has come."""
    ev = self.pending
    if ev is None:
      return
    if interrupts.requested:
      self.logger.log("event", ev.env_steps, {"event": "evaluation abandoned (interrupt)",
                                              "eval_decisions_done": ev.done})
      self.pending = None
      return
    n = self.eval_pacer.size(self.evaluation.limit)
    ev.carry, segment_seconds = timed(self.eval_advance, ev.policy, ev.carry, jnp.int32(n))
    start = time.perf_counter()
    finished = bool(self.eval_done(ev.carry))
    ev.done = int(np.max(ev.carry[0]))
    self.eval_pacer.observe(n, segment_seconds)
    metrics = jax.device_get(self.eval_finish(ev.carry)) if finished else None
    ev.seconds += segment_seconds + time.perf_counter() - start
    if finished:
      self.last_eval = self.log("eval", ev.env_steps, {**metrics, "eval_wall_seconds": ev.seconds,
                                                       "process_seconds": ev.process_seconds})
      self.evals.append((ev.env_steps, ev.process_seconds, metrics["eval_return"]))
      self.pending = None
      self.save_policy(policy=ev.policy)
    self._show(bar)

  def finish_eval(self, interrupts: Interrupts, bar) -> None:
    """Runs the evaluation in progress to its end (or abandons it on Ctrl-C)."""
    while self.pending is not None:
      self.advance_eval(interrupts, bar)

  def _show(self, bar, record: Optional[dict] = None) -> None:
    """The bar's postfix (``report.bar_text``), ``record`` the latest training metrics if given."""
    if record is not None:
      self.last_record = {k: mean(v) for k, v in record.items()}
    pending = None if self.pending is None else (self.pending.env_steps, self.pending.done, self.evaluation.limit)
    shown = self.target if self.held_name == "decision_dt" else None  # contextual Δ: no one Δ to show
    bar.set_postfix_str(bar_text(self.last_eval, self.last_record, shown, self.train_rate, pending),
                        refresh=True)

  def _boundary(self, iteration: int) -> int:
    cfg = self.config
    return call_boundary(iteration, cfg.iterations_per_chunk, cfg.iterations,
                         self.setup.eval_every_iterations, cfg.prefill_iterations)

  def loop(self, state, interrupts: Interrupts, bar):
    """Chunks of ``iterations_per_chunk`` iterations, each run in paced calls; one train record
    per chunk (and one for the part of a chunk a Ctrl-C cut short)."""
    cfg, setup = self.config, self.setup
    iteration = _first(state.iteration)
    calls, steps, seconds, loop_start = 0, 0, 0.0, time.perf_counter()
    while iteration < cfg.iterations and not interrupts.requested:
      n = self.chunk_pacer.size(self._boundary(iteration) - iteration)
      (state, metrics), elapsed = timed(self.chunk, state, jnp.int32(n), jnp.int32(iteration),
                                        self.chunk_length)
      metrics = jax.device_get(metrics)
      if self.ckpt.failure is not None:  # a save in the background failed: stop now
        raise checkpoint.SaveError(self.ckpt.failure)
      self.chunk_pacer.observe(n, elapsed)
      self.train_rate = n * cfg.num_envs / elapsed
      if iteration < cfg.prefill_iterations <= iteration + n:
        self.chunk_pacer.restart()
      iteration += n
      calls, steps = calls + 1, steps + n * cfg.num_envs * len(self.seeds)
      seconds += elapsed
      bar.update(n * cfg.num_envs)
      self._show(bar, metrics)
      self.advance_eval(interrupts, bar)
      chunk_end = iteration % cfg.iterations_per_chunk == 0
      if chunk_end or interrupts.requested or iteration >= cfg.iterations:
        timing = {"chunk_calls": calls, "chunk_seconds": seconds, "steps_per_second": steps / seconds,
                  "process_seconds": process_seconds()}
        # the last call's metrics are the chunk's (so far): the state sums a chunk's calls into one
        record = self.log("train", _first(metrics["env_steps"]), {**metrics, **timing})
        if chunk_end:
          self.chunk_decision_dt.append((_first(metrics["env_steps"]), float(np.min(metrics[self.held_name]))))
        calls, steps, seconds = 0, 0, 0.0
        self._show(bar, record)
        if not chunk_end:
          break
        if setup.run.max_seconds is not None and time.perf_counter() - loop_start >= setup.run.max_seconds:
          self.out_of_time = iteration < cfg.iterations
      if setup.eval_every_iterations and iteration % setup.eval_every_iterations == 0:
        self.start_eval(state, _first(metrics["env_steps"]), interrupts, bar)
      if not chunk_end:
        continue
      chunk_index = iteration // cfg.iterations_per_chunk
      if setup.run.checkpoint_every and chunk_index % setup.run.checkpoint_every == 0:
        self.finish_eval(interrupts, bar)  # a checkpoint follows every evaluation of its steps
        self.ckpt.save(self._kept(state))  # written in the background, while the next calls run
      if self.out_of_time:
        break
    return state

  def close(self) -> None:
    if self.logger is not None:
      self.logger.close()
    self.ckpt.close()  # waits for saves in flight: they complete (atomically) or never appear


def run(setup: Setup) -> int:
  """Trains to the budget (or a Ctrl-C); returns the exit code."""
  runner = Runner(setup)
  cfg = setup.config
  total = cfg.trained_env_steps
  try:
    with Interrupts() as interrupts:
      state = runner.initial_state()
      start_step = _first(state.env_steps)
      if setup.resuming:
        print(f"resuming from env step {start_step} (checkpoint {runner.resume_step})", flush=True)
      print(f"compiling (chunks of up to {cfg.iterations_per_chunk} iterations x {cfg.num_envs} envs"
            f"{', evaluation of ' + str(cfg.eval_envs) + ' episodes' if setup.eval_every_iterations else ''}"
            f"; {setup.env.config.physics_label} on {jax.default_backend()})", flush=True)
      compile_seconds = runner.compile(state)
      runner.logger.log("event", start_step, {"event": "compiled", "compile_seconds": compile_seconds})
      print(f"compiled in {compile_seconds:.0f} s", flush=True)
      with tqdm(total=total, initial=min(start_step, total), unit="step", unit_scale=True,
                dynamic_ncols=True, disable=not setup.run.progress, smoothing=0.3) as bar:
        if setup.eval_every_iterations and not setup.resuming:
          runner.start_eval(state, start_step, interrupts, bar)  # the untrained policy: the curve's start
          bar.unpause()  # the bar's rate and ETA start with training, not with a blocking evaluation
        state = runner.loop(state, interrupts, bar)
        runner.finish_eval(interrupts, bar)
        env_steps = _first(state.env_steps)
        if setup.eval_every_iterations and not interrupts.requested \
            and runner.last_eval.get("env_steps") != env_steps:
          runner.start_eval(state, env_steps, interrupts, bar)
          runner.finish_eval(interrupts, bar)
      policy_steps = runner.last_eval.get("env_steps")
      if policy_steps != env_steps:  # the final state has no evaluation (none run, or one cut short)
        runner.save_policy(state)
        policy_steps = env_steps
      saved = runner.ckpt.save(state, wait=True)
      reached = time_to_returns(runner.evals, getattr(setup.env, "return_thresholds", ()))
      runner.logger.log("event", env_steps, {
          "event": "interrupted" if interrupts.requested else
                   "time budget reached" if runner.out_of_time else "finished",
          "checkpoint_step": saved, "policy_env_steps": policy_steps, "train_chunk_traces": runner.traces,
          "time_to_return": reached})
  except BaseException as e:  # noqa: BLE001 - record why the run stopped, then re-raise
    if runner.logger is not None:  # None: it stopped before writing anything
      runner.logger.log_error(e)
    raise
  finally:
    runner.close()
  report.finish(setup, runner, env_steps, saved, reached, interrupts.requested)
  return interrupts.exit_code if interrupts.requested else 0

"""Trains one env in several modes with several seeds at once (vmapped) and writes the raw curves.

The runs behind Figs. 2-5: every mode gets the same budget of total decisions. For each mode one
``jax.jit(jax.vmap(train_chunk))`` advances all seeds together; between chunks the host evaluates
(deterministic policy) and appends one CSV row per seed, so an interrupted run keeps its curves.

    python experiments/train_modes.py --env hopper --seeds 3 --total-decisions 1000000
    python experiments/train_modes.py --env hopper --seeds 2 --total-decisions 60000 --num-envs 16 \
        --tag cpu_small        # the reduced CPU scale

Writes, under ``--out`` (default experiments/results/):
  curves_<env>_<tag>.csv             one row per (mode, seed, chunk)
  policy_<env>_<mode>_<tag>.msgpack  normaliser + actor of every seed at the last evaluation (Figs. 3, 5)
  run_<env>_<tag>.json               settings, machine, compile and wall times, chunks done per mode
All three are rewritten as the run goes (CSV rows per chunk, the others at every evaluation), so a
run that is killed keeps what it had. ``--max-minutes`` ends each mode's loop on a wall-clock budget.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import functools
import os
import pathlib
import platform
import sys
import time

import flax.serialization
import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
import envs  # noqa: E402
from ctc_jax import TrainConfig, make_evaluate, make_train  # noqa: E402
from ctc_jax.evaluate import deployed_policy  # noqa: E402
from ctc_jax.config import DUAL_ESTIMATORS, DUAL_UPDATES, EVAL_TIME_ACTIONS  # noqa: E402
from envs.config import TIME_MAPS  # noqa: E402
from ctc_jax.logger import write_json  # noqa: E402

COLUMNS = ("mode", "seed", "chunk", "env_steps", "grad_steps", "sim_seconds", "wall_seconds",
           "episode_return", "episode_decisions", "episode_seconds", "episode_decision_dt", "lam",
           "alpha", "entropy", "blowups", "eval_return", "eval_decisions", "eval_seconds",
           "eval_decision_dt", "decision_dt", "policy_penalty", "pooled_decision_dt", "dual_penalty",
           "episode_pooled_decision_dt", "eval_pooled_decision_dt", "eval_rule_decision_dt_expected",
           "eval_rule_decision_dt_tanh_mean", "deterministic_decision_dt", "deterministic_episode_return",
           "deterministic_episode_decision_dt")
"""``decision_dt``: mean decision time of the decisions collected in the chunk (on-policy,
decision-weighted); ``pooled_decision_dt``: the dual window's mean (what ``collected`` feeds the
dual); ``dual_penalty``: the mean n·δ/Δ − 1 the dual saw; ``policy_penalty``: the same for δ sampled
on replay states (Eq. 14's estimate); ``episode_*``: means over the episodes that finished in the
chunk (``episode_decision_dt`` is Eq. 7's per-episode ratio, ``episode_pooled_decision_dt`` their
Σ seconds / Σ decisions); ``eval_rule_decision_dt_*``: the decision time each deterministic time
rule picks on the states the evaluation visited."""


def parse(argv=None):
  p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  p.add_argument("--env", default="hopper", choices=list(envs.TASKS))
  p.add_argument("--modes", nargs="+", default=list(envs.MODES), choices=list(envs.MODES))
  p.add_argument("--seeds", type=int, default=3)
  p.add_argument("--total-decisions", type=int, default=1_000_000, help="per mode and seed")
  p.add_argument("--num-envs", type=int, default=256)
  p.add_argument("--iterations-per-chunk", type=int, default=None,
                 help="default: about 50 chunks over the budget")
  p.add_argument("--updates-per-step", type=int, default=None,
                 help="gradient steps per iteration (default: num_envs/8, update-to-data 1/8)")
  p.add_argument("--batch-size", type=int, default=256)
  p.add_argument("--learning-starts", type=int, default=10_000)
  p.add_argument("--eval-every", type=int, default=5, help="chunks between evaluations")
  p.add_argument("--eval-envs", type=int, default=16)
  p.add_argument("--physics", default="exact")
  p.add_argument("--dual-estimator", default=TrainConfig.dual_estimator, choices=DUAL_ESTIMATORS,
                 help="what the dual (constrained mode) measures; see TrainConfig")
  p.add_argument("--dual-update", default=TrainConfig.dual_update, choices=DUAL_UPDATES)
  p.add_argument("--dual-lr", type=float, default=TrainConfig.dual_lr)
  p.add_argument("--dual-window", type=int, default=TrainConfig.dual_window)
  p.add_argument("--dual-kp", type=float, default=TrainConfig.dual_kp)
  p.add_argument("--dual-kd", type=float, default=TrainConfig.dual_kd)
  p.add_argument("--dual-margin", type=float, default=TrainConfig.dual_margin,
                 help="the dual holds the mean decision time at (1 + margin)·Δ")
  p.add_argument("--init-lambda", type=float, default=TrainConfig.init_lambda)
  p.add_argument("--deterministic-envs", type=int, default=TrainConfig.deterministic_envs,
                 help="envs acting with the deployed policy (their decisions also feed the dual)")
  p.add_argument("--time-map", default=envs.EnvConfig.time_map, choices=TIME_MAPS)
  p.add_argument("--entropy-per-time", action=argparse.BooleanOptionalAction,
                 default=TrainConfig.entropy_per_time)
  p.add_argument("--eval-time-action", default=TrainConfig.eval_time_action, choices=EVAL_TIME_ACTIONS)
  p.add_argument("--hidden", type=int, nargs="+", default=[256, 256])
  p.add_argument("--max-minutes", type=float, default=None,
                 help="wall-clock budget per mode's training loop (compiles excluded): stop after the chunk "
                      "that crosses it, evaluate, save, go on to the next mode")
  p.add_argument("--tag", default="gpu")
  p.add_argument("--out", default=os.path.join(os.path.dirname(os.path.abspath(__file__)), "results"))
  args = p.parse_args(argv)
  if args.seeds < 1:
    p.error("--seeds must be >= 1")
  if args.max_minutes is not None and not args.max_minutes > 0:
    p.error("--max-minutes must be > 0")
  return args


def train_config(args) -> TrainConfig:
  iterations = max(1, args.total_decisions // args.num_envs)
  per_chunk = args.iterations_per_chunk or max(1, iterations // 50)
  updates = args.updates_per_step or max(1, args.num_envs // 8)
  return TrainConfig(
      num_envs=args.num_envs, total_env_steps=args.total_decisions, iterations_per_chunk=per_chunk,
      batch_size=args.batch_size, updates_per_step=updates,
      buffer_size=min(1_000_000, max(args.total_decisions, args.num_envs)),
      learning_starts=args.learning_starts, actor_hidden=tuple(args.hidden),
      critic_hidden=tuple(args.hidden), eval_envs=args.eval_envs,
      dual_estimator=args.dual_estimator, dual_update=args.dual_update, dual_lr=args.dual_lr,
      dual_window=args.dual_window, dual_kp=args.dual_kp, dual_kd=args.dual_kd, init_lambda=args.init_lambda,
      dual_margin=args.dual_margin,
      deterministic_envs=args.deterministic_envs,
      entropy_per_time=args.entropy_per_time,
      eval_time_action=args.eval_time_action).validate(jax.device_count())


def save_policy(args, mode: str, state) -> None:
  """Normaliser + actor of every seed; rewritten at every evaluation so a cut run keeps one."""
  policy = deployed_policy(state)
  path = os.path.join(args.out, f"policy_{args.env}_{mode}_{args.tag}.msgpack")
  with open(path + ".tmp", "wb") as f:
    f.write(flax.serialization.to_bytes(jax.device_get(policy)))
  os.replace(path + ".tmp", path)


def run_mode(args, mode: str, config: TrainConfig, writer, csv_file, progress) -> dict:
  """Trains all seeds of one mode; ``progress(record)`` is called after every evaluation."""
  env = envs.make(args.env, mode=mode, physics=args.physics, time_map=args.time_map)
  init, train_chunk, _ = make_train(config, env)
  keys = jax.random.split(jax.random.PRNGKey(0), args.seeds)

  start = time.perf_counter()
  state = jax.jit(jax.vmap(init))(keys)
  # the iteration count is passed unbatched, so no gradient step is computed during prefill
  ipc = jnp.int32(config.iterations_per_chunk)
  chunk_compiled = jax.jit(jax.vmap(train_chunk, in_axes=(0, None, None))).lower(
      state, ipc, jnp.int32(0)).compile()
  eval_keys = lambda c: jax.random.split(jax.random.PRNGKey(10_000 + c), args.seeds)
  evaluate = jax.jit(jax.vmap(make_evaluate(config, env))).lower(state, eval_keys(0)).compile()
  compile_seconds = time.perf_counter() - start
  print(f"[{args.env}/{mode}] compiled (train chunk + evaluation) in {compile_seconds:.0f} s; "
        f"{config.num_chunks} chunks of {config.iterations_per_chunk} iterations x {config.num_envs} envs "
        f"x {args.seeds} seeds", flush=True)

  record = {"compile_seconds": compile_seconds, "train_seconds": 0.0, "chunks_done": 0,
            "chunks_planned": config.num_chunks, "stopped_early": False}
  budget = None if args.max_minutes is None else 60.0 * args.max_minutes
  start = time.perf_counter()
  for c in range(config.num_chunks):
    state, metrics = chunk_compiled(state, ipc, jnp.int32(c * config.iterations_per_chunk))
    out_of_time = budget is not None and time.perf_counter() - start >= budget
    last = c + 1 == config.num_chunks or out_of_time
    evals = {}
    if (c + 1) % args.eval_every == 0 or last:
      evals = evaluate(state, eval_keys(c))
    metrics = jax.device_get({**metrics, **evals})
    wall = time.perf_counter() - start
    for s in range(args.seeds):
      row = {k: float(np.asarray(v)[s]) for k, v in metrics.items() if k in COLUMNS}
      writer.writerow({"mode": mode, "seed": s, "chunk": c, "wall_seconds": round(wall, 3), **row})
    csv_file.flush()
    m = lambda k: float(np.nanmean(np.asarray(metrics[k]))) if k in metrics else float("nan")
    print(f"[{args.env}/{mode}] chunk {c + 1}/{config.num_chunks} steps {int(m('env_steps')):,} "
          f"ret {m('episode_return'):8.1f} eval {m('eval_return'):8.1f} dt {m('decision_dt'):.4f} "
          f"eval_dt {m('eval_decision_dt'):.4f} lam {m('lam'):.3f} ({wall:.0f} s)", flush=True)
    record.update(train_seconds=wall, chunks_done=c + 1, stopped_early=out_of_time and c + 1 < config.num_chunks)
    if evals:
      save_policy(args, mode, state)
      progress(record)
    if out_of_time:
      print(f"[{args.env}/{mode}] stopped: --max-minutes {args.max_minutes} reached after chunk {c + 1}",
            flush=True)
      break
  return record


def main(argv=None):
  args = parse(argv)
  config = train_config(args)
  for mode in args.modes:  # refuse bad settings before anything compiles
    envs.make_config(args.env, mode=mode, physics=args.physics, time_map=args.time_map)
  os.makedirs(args.out, exist_ok=True)
  device = jax.devices()[0]
  info = {"env": args.env, "device": f"{device.platform}:{device.device_kind}", "jax": jax.__version__,
          "host": f"{platform.machine()}, {os.cpu_count()} CPUs",
          "args": vars(args), "train_config": dataclasses.asdict(config), "modes": {}}
  curves = os.path.join(args.out, f"curves_{args.env}_{args.tag}.csv")
  with open(curves, "w", newline="") as f:
    writer = csv.DictWriter(f, COLUMNS)
    writer.writeheader()
    def progress(mode, record):  # run_mode calls it after every evaluation, the last chunk's included
      info["modes"][mode] = dict(record)
      write_json(pathlib.Path(args.out) / f"run_{args.env}_{args.tag}.json", info)

    for mode in args.modes:
      run_mode(args, mode, config, writer, f, functools.partial(progress, mode))
  print(f"wrote {curves}")


if __name__ == "__main__":
  main()

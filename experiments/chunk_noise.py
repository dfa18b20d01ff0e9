"""How much of the chunk-to-chunk spread of the on-policy decision time is sampling noise.

Takes a committed ``train_modes.py`` policy and acts with it, frozen (the stochastic training policy,
its normalizer fixed), in as many sampling envs as the run had, for ``--chunks`` chunks of the run's
``iterations_per_chunk`` decisions per env, with auto-resets as in training. The spread of the chunk
means then comes from the envs and the policy's sampling alone, with no learning and no dual: it is
the floor below which no dual can bring the training chunks' spread at that batch. Compared with the
spread of the training chunks after the first half (from the run's curves), it says how much of the
latter the dual could remove.

The envs of this rollout start from reset together, and their episodes stay in step for many
episodes (in training the random warm-up puts them out of step), so the spread of the chunk means
across chunks would add the episode's phase. The floor is computed instead from each env's own
chunk means: with independent envs, a chunk's mean over N envs has s.d. σ₁/√N, σ₁ the s.d. of one
env's chunk mean (over envs and chunks, after the burn-in).

    python experiments/chunk_noise.py --env hopper --tag cpu_margin8_s23 --chunks 40
Writes results/chunk_noise_<env>_<tag>.json.
"""

from __future__ import annotations

import csv
import dataclasses
import pathlib

import jax
import jax.numpy as jnp
import numpy as np

from ctc_jax import TrainConfig, make_policy  # noqa: E402
from ctc_jax.cli import cli  # noqa: E402
from ctc_jax.run.logger import write_json  # noqa: E402
from eval_rules import RESULTS, load_run, run_env  # noqa: E402


@dataclasses.dataclass(frozen=True)
class Args:
  env: str = "hopper"
  tag: str = "cpu_margin8_s23"
  mode: str = "constrained"
  chunks: int = 40
  """Chunks of frozen-policy acting per seed that are measured."""
  burn_in: int = 10
  """Chunks acted and dropped first: the envs all start from reset together, and their episodes
  stay in step for a while (which would add the episode's phase to the chunk means)."""
  results: pathlib.Path = RESULTS


def make_rollout(config: TrainConfig, env, num_envs: int, iterations: int):
  """``rollout(policy, key) -> (iterations, num_envs)`` n·δ of every decision."""
  sampled = make_policy(config, env.config, env.action_size, deterministic=False)

  def rollout(policy, key):
    key_reset, key_act = jax.random.split(key)
    env_state = jax.vmap(env.reset)(jax.random.split(key_reset, num_envs))

    def body(env_state, key):
      action, _ = sampled(policy, env_state.obs, key=key)
      env_state = jax.vmap(env.step)(env_state, action)
      return env_state, env_state.decision_dt.astype(jnp.float32)

    _, dts = jax.lax.scan(body, env_state, jax.random.split(key_act, iterations))
    return dts

  return rollout


def training_chunks(results: pathlib.Path, env: str, tag: str, mode: str) -> dict[int, np.ndarray]:
  """Per seed index, the on-policy chunk means of the run's second half (seconds)."""
  rows = [r for r in csv.DictReader(open(results / f"curves_{env}_{tag}.csv")) if r["mode"] == mode]
  out = {}
  for seed in sorted({int(r["seed"]) for r in rows}):
    x = np.array([float(r["decision_dt"]) for r in rows if int(r["seed"]) == seed])
    out[seed] = x[len(x) // 2:]
  return out


def main(args: Args) -> dict:
  run, train, policy = load_run(args.results, args.env, args.tag, args.mode)
  env = run_env(run, args.env, args.mode)
  config = TrainConfig(**train)
  target = env.config.target_decision_dt
  num_envs = config.num_envs - config.deterministic_envs
  per_chunk = config.iterations_per_chunk
  rollout = jax.jit(jax.vmap(make_rollout(config, env, num_envs, per_chunk * (args.burn_in + args.chunks))))
  seeds = jax.tree.leaves(policy)[0].shape[0]
  dts = np.asarray(jax.device_get(rollout(policy, jax.random.split(jax.random.PRNGKey(30_000), seeds))))
  # (seeds, chunks, envs): each env's mean over each chunk, relative to Δ
  env_chunks = dts.reshape(seeds, -1, per_chunk, num_envs).mean(2)[:, args.burn_in:] / target
  trained = training_chunks(args.results, args.env, args.tag, args.mode)
  out = {"env": args.env, "tag": args.tag, "mode": args.mode, "num_envs": num_envs,
         "iterations_per_chunk": per_chunk, "chunks": args.chunks, "burn_in": args.burn_in,
         "device": f"{jax.devices()[0].platform}:{jax.devices()[0].device_kind}", "target_decision_dt": target,
         "seeds": []}
  for s in range(seeds):
    frozen, live = env_chunks[s], trained[s] / target
    lag1 = lambda x: float(np.corrcoef(x[:-1], x[1:])[0, 1])
    row = {"frozen_mean": float(frozen.mean()), "frozen_env_sd": float(frozen.std(ddof=1)),
           "frozen_floor_sd": float(frozen.std(ddof=1) / np.sqrt(num_envs)),
           "training_mean": float(live.mean()), "training_sd": float(live.std(ddof=1)),
           "training_lag1": lag1(live), "training_chunks": len(live)}
    out["seeds"].append(row)
    print(f"{args.env}/{args.tag} seed index {s}: frozen policy mean {row['frozen_mean']:.3f}·Δ, one env's "
          f"chunk s.d. {row['frozen_env_sd']:.3f}, floor for {num_envs} envs {row['frozen_floor_sd']:.3f}; "
          f"training second half mean {row['training_mean']:.3f} s.d. {row['training_sd']:.3f} "
          f"lag-1 {row['training_lag1']:+.2f}", flush=True)
  write_json(args.results / f"chunk_noise_{args.env}_{args.tag}.json", out)
  return out


if __name__ == "__main__":
  main(cli(Args))

"""Policy transfer across simulators: a saved deterministic policy's episodes in MJX with each physics
profile and in Gymnasium's own env (C MuJoCo, float64, the simulator the paper used).

A policy trained with ``fast`` physics is only useful if it scores the same under ``exact`` and in
Gymnasium; the reverse check covers a policy trained with ``exact``. Per seed, the same number of
episodes in every simulator; the difference of each simulator's mean return to the training
simulator's is given with Welch's 95 % interval over episodes.

Verdict per (seed, simulator): **holds** if the 95 % interval of the difference lies within
±``margin`` × |training simulator's mean| (default 10 %); **fails** if the whole interval lies
outside it; otherwise **not established**. Pooled over seeds (the policies a training command
gives, rather than one of them): the mean over seeds of the per-seed differences, its Welch
interval, and two verdicts against ±``margin`` × the training simulator's mean over seeds:
``within`` (two-sided, as per seed) and ``no_worse`` (one-sided non-inferiority at 95 %: the
difference's lower bound lies above −margin; fails if its upper bound lies below).

    python experiments/paper/policy_transfer.py --env hopper --tag gpu_ept0 --episodes 16
Writes results/policy_transfer_<env>_<tag>.json. The same check of a run of yours:

    python experiments/paper/policy_transfer.py --run-dir runs/hopper-constrained-s0-... --episodes 16
writes RUN_DIR/policy_transfer.json.
"""

from __future__ import annotations

import dataclasses
import json
import pathlib
import time

import jax
import jax.numpy as jnp
import numpy as np

from ctc_jax import TrainConfig  # noqa: E402
from ctc_jax.cli import cli  # noqa: E402
from ctc_jax.evaluate import make_evaluate_policy  # noqa: E402
from ctc_jax.run.logger import write_json  # noqa: E402
from ctc_jax.saved import policy_action  # noqa: E402
from envs import mjx_linesearch, physics, reference  # noqa: E402
from envs.state import EpisodeStats  # noqa: E402
from eval_rules import load_run, load_run_dir, run_env  # noqa: E402
from transfer_stats import pooled_comparison, verdict, welch_interval  # noqa: E402

RESULTS = pathlib.Path(__file__).resolve().parent.parent / "results"


@dataclasses.dataclass(frozen=True)
class Args:
  env: str = "hopper"
  tag: str = "gpu_ept0"
  mode: str = "constrained"
  episodes: int = 16
  """Episodes per seed and simulator."""
  simulators: tuple[str, ...] = ("exact", "fast", "gymnasium")
  """MJX physics profiles (under MJX's own line search on every platform), ``<profile>_closed_form``
  (the profile with the closed-form line search, ``linesearch=closed_form``), ``warp_<profile>`` (the profile on MJX's MuJoCo Warp
  backend, which needs warp-lang), and ``gymnasium`` (C MuJoCo)."""
  margin: float = 0.10
  """Relative margin of the verdict (fraction of the training simulator's mean return)."""
  results: pathlib.Path = RESULTS
  out: str | None = None
  """JSON path; default results/policy_transfer_<env>_<tag>.json."""
  episode_seed: int = 0
  """Which episodes: 0 gives the committed runs' episodes; another value gives episodes disjoint from
  them (a fresh, confirmatory sample), in MJX and in Gymnasium alike."""
  run_dir: pathlib.Path | None = None
  """A ``train.py`` run directory: its deployed policy (``policy.msgpack``: the last evaluation's, or
  the final state's where that was not evaluated)
  in the env, mode and physics it trained with, instead of a committed run (--env, --tag and
  --mode are then read from it); the JSON goes to RUN_DIR/policy_transfer.json unless --out."""
  merge: bool = False
  """Keep the simulators already in the JSON at --out that are not run now (e.g. MJX on a GPU,
  then Gymnasium on a CPU), and compare them all."""


GYM_EPISODES_PER_SEED = 1000  # Gymnasium seeds of one policy seed and episode seed: a block this long


def mjx_keys(episode_seed: int, seeds: int, episodes: int) -> jax.Array:
  """One evaluation key per (seed, episode); episode seed 0 is the committed runs' keys."""
  key = jax.random.PRNGKey(30_000)
  if episode_seed:
    key = jax.random.fold_in(key, episode_seed)
  return jax.random.split(key, seeds * episodes).reshape(seeds, episodes, -1)


def gym_seed(episode_seed: int, seed: int, episode: int) -> int:
  """Gymnasium's reset seed of one episode; episode seed 0 is the committed runs' seeds."""
  if not 0 <= episode < GYM_EPISODES_PER_SEED:
    raise ValueError(f"at most {GYM_EPISODES_PER_SEED} Gymnasium episodes per seed, got episode {episode}")
  return 40_000 + 100_000 * episode_seed + GYM_EPISODES_PER_SEED * seed + episode


def mjx_episodes(env, config: TrainConfig, policy: dict, seeds: int, episodes: int,
                 episode_seed: int = 0) -> dict:
  """Per-episode metrics (seeds, episodes) in MJX: one episode per evaluation key."""
  evaluate = make_evaluate_policy(config.replace(eval_envs=1), env)
  keys = mjx_keys(episode_seed, seeds, episodes)
  names = ("eval_return", "eval_decisions", "eval_decision_dt")
  if env.config.backend == "warp":
    # MJX 3.17's Warp bridge fails on a vmap around the evaluation's own (its while loop): the same
    # episodes, one call each.
    one = jax.jit(evaluate)
    runs = [[jax.device_get(one(jax.tree.map(lambda x: x[s], policy), keys[s, e]))
             for e in range(episodes)] for s in range(seeds)]
    return {k: np.asarray([[float(m[k]) for m in row] for row in runs]) for k in names}
  per_seed = jax.vmap(jax.vmap(evaluate, in_axes=(None, 0)), in_axes=(0, 0))
  metrics = jax.device_get(jax.jit(per_seed)(policy, keys))
  return {k: np.asarray(metrics[k]) for k in names}


def gym_episodes(env, config: TrainConfig, policy: dict, seeds: int, episodes: int,
                 episode_seed: int = 0) -> dict:
  """The same in Gymnasium's env, the policy run on the host one decision at a time with the
  deployed action of the MJX evaluation (time rule, and the budget guard where it is on)."""
  env_config = env.config

  @jax.jit
  def act(seed_policy, obs, episode):
    action = policy_action(config, env, seed_policy, obs, episode)
    if env_config.learns_dt:
      return action[: env.action_size - 1], env_config.sim_dt_from_action(env_config.time_action(action))
    return action, jnp.asarray(env_config.sim_dt_ori, jnp.float32)

  out = {k: np.zeros((seeds, episodes)) for k in ("eval_return", "eval_decisions", "eval_decision_dt")}
  for s in range(seeds):
    seed_policy = jax.tree.map(lambda x: x[s], policy)
    for e in range(episodes):
      episode = [EpisodeStats.zeros()]  # the running totals the budget guard reads

      def step(obs):
        torques, sim_dt = act(seed_policy, jnp.asarray(obs), episode[0])
        episode[0] = episode[0].advance(env_config.frame_skip * sim_dt, 0.0)
        return np.asarray(torques), np.asarray(sim_dt)

      ep = reference.ctc_episode(env.name, env_config, step, seed=gym_seed(episode_seed, s, e))
      out["eval_return"][s, e], out["eval_decisions"][s, e] = ep["return"], ep["decisions"]
      out["eval_decision_dt"][s, e] = ep["decision_dt"]
  return out


def simulator_profile(sim: str) -> str:
  """The physics profile that simulator name ``sim`` runs (``gymnasium`` checks against exact)."""
  if sim == "gymnasium":
    return "exact"
  if sim.startswith("warp_"):
    return sim[len("warp_"):]
  return sim.removesuffix("_closed_form")


def simulator_env(run: dict, args: Args, sim: str):
  """The env to run ``sim`` in (Gymnasium's episodes take their settings from the exact one)."""
  if sim == "gymnasium":
    return run_env(run, args.env, args.mode, physics="exact")
  if sim.startswith("warp_"):  # one world: mjx_episodes runs warp episodes one call each
    return run_env(run, args.env, args.mode, physics=sim[len("warp_"):], backend="warp",
                   max_worlds=1)
  if sim.endswith("_closed_form"):
    return run_env(run, args.env, args.mode, physics=sim[:-len("_closed_form")],
                   linesearch="closed_form")
  # a plain profile name is the profile under MJX's own search, whatever auto picks here
  return run_env(run, args.env, args.mode, physics=sim,
                 linesearch=mjx_linesearch.mjx_search(jax.default_backend()))


def compare(out: dict, margin: float) -> None:
  """Adds ``comparisons`` (per seed) and ``pooled`` of every simulator in ``out`` against the
  training one (if that one ran), and prints them."""
  trained_with = out["trained_with"]
  if trained_with not in out["simulators"]:
    return
  base = np.asarray(out["simulators"][trained_with]["eval_return"], float)
  out["comparisons"], out["pooled"] = {}, {}
  for sim, m in out["simulators"].items():
    if sim == trained_with:
      continue
    rows = []
    for s in range(base.shape[0]):
      diff, half, _ = welch_interval(np.asarray(m["eval_return"][s]), base[s])
      bound = margin * abs(float(base[s].mean()))
      rows.append({"seed": s, "mean": float(np.mean(m["eval_return"][s])),
                   "trained_sim_mean": float(base[s].mean()), "difference": diff,
                   "ci95_half_width": half, "bound": bound, "verdict": verdict(diff, half, bound)})
      print(f"  seed {s}: {sim} − {trained_with} = {diff:+.1f} ± {half:.1f} (bound ±{bound:.1f}): "
            f"{rows[-1]['verdict']}", flush=True)
    out["comparisons"][sim] = rows
    pooled = out["pooled"][sim] = pooled_comparison(np.asarray(m["eval_return"], float), base, margin)
    print(f"  pooled over {base.shape[0]} seeds: {sim} − {trained_with} = {pooled['difference']:+.1f} ± "
          f"{pooled['ci95_half_width']:.1f} (bound ±{pooled['bound']:.1f}): within "
          f"{pooled['within']}, no worse {pooled['no_worse']}", flush=True)


def main(args: Args) -> dict:
  if args.run_dir is not None:
    try:
      run, train, policy = load_run_dir(args.run_dir)
    except (OSError, ValueError) as e:
      raise SystemExit(f"policy_transfer.py: error: {e}") from None
    args = dataclasses.replace(args, env=run["env"], mode=run["args"]["mode"], tag=args.run_dir.name,
                               out=args.out or str(args.run_dir / "policy_transfer.json"))
  else:
    for sim in args.simulators:  # a bad name fails before the committed run is read
      try:
        physics.get(args.env, simulator_profile(sim))
      except ValueError as e:
        raise SystemExit(f"policy_transfer.py: error: simulator {sim!r}: {e}") from None
    run, train, policy = load_run(args.results, args.env, args.tag, args.mode)
  sim_envs = {}
  for sim in args.simulators:  # warp without warp-lang fails before anything runs
    try:
      sim_envs[sim] = simulator_env(run, args, sim)
    except ValueError as e:
      raise SystemExit(f"policy_transfer.py: error: simulator {sim!r}: {e}") from None
  if "gymnasium" in args.simulators and args.episodes > GYM_EPISODES_PER_SEED:
    raise SystemExit(f"policy_transfer.py: error: at most {GYM_EPISODES_PER_SEED} episodes per seed "
                     f"with gymnasium, got {args.episodes}")
  config = TrainConfig.of(**train)
  trained_with = run["args"].get("physics", "exact")
  seeds = jax.tree.leaves(policy)[0].shape[0]
  out = {"env": args.env, "tag": args.tag, "mode": args.mode, "trained_with": trained_with,
         "trained_on": run.get("device"), "episodes": args.episodes,
         "episode_seed": args.episode_seed, "margin": args.margin,
         "device": f"{jax.devices()[0].platform}:{jax.devices()[0].device_kind}",
         "eval_time_action": config.eval_time_action, "simulators": {}}
  path = pathlib.Path(args.out or args.results / f"policy_transfer_{args.env}_{args.tag}.json")
  if args.merge and path.exists():
    old = json.loads(path.read_text())
    if old.get("episode_seed", 0) != args.episode_seed or old["episodes"] != args.episodes:
      raise SystemExit(f"policy_transfer.py: error: {path} holds other episodes (episodes "
                       f"{old['episodes']}, episode seed {old.get('episode_seed', 0)}); not merged")
    out["simulators"] = {k: v for k, v in old["simulators"].items() if k not in args.simulators}
    out["devices"] = {k: old.get("devices", {}).get(k, old["device"]) for k in out["simulators"]}
  out.setdefault("devices", {})
  for sim in args.simulators:
    start = time.perf_counter()
    env = sim_envs[sim]
    run_sim = gym_episodes if sim == "gymnasium" else mjx_episodes
    metrics = run_sim(env, config, policy, seeds, args.episodes, args.episode_seed)
    out["simulators"][sim] = {k: v.round(5).tolist() for k, v in metrics.items()}
    out["simulators"][sim]["wall_seconds"] = time.perf_counter() - start
    out["devices"][sim] = out["device"]
    print(f"{args.env}/{args.tag} in {sim:9s}: return per seed {metrics['eval_return'].mean(1).round(1)} "
          f"(episode s.d. {metrics['eval_return'].std(1, ddof=1).round(1)}), decision time "
          f"{metrics['eval_decision_dt'].mean(1).round(5)} s ({time.perf_counter() - start:.0f} s)", flush=True)
    write_json(path, out)
  compare(out, args.margin)
  write_json(path, out)
  return out


if __name__ == "__main__":
  main(cli(Args))

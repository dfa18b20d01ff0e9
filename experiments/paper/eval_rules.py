"""The deployed (deterministic) policy under each time rule: return and decision time per seed.

Loads the policies ``train_modes.py`` saved and evaluates each seed with the time action at the
stochastic policy's expected δ (``expected``) and at tanh of the mean (``tanh_mean``), each with
and without the budget guard (``+guard``), on the same evaluation keys, so every rule sees the same
initial states.

    python experiments/paper/eval_rules.py --env hopper --tag cpu_budget --episodes 16
Writes results/eval_rules_<env>_<tag>.json.
"""

from __future__ import annotations

import dataclasses
import json
import pathlib

import jax
import numpy as np
import tyro

import envs  # noqa: E402
from ctc_jax import TrainConfig  # noqa: E402
from ctc_jax import saved  # noqa: E402
from ctc_jax.sac.config import EVAL_TIME_ACTIONS, json_fields  # noqa: E402
from ctc_jax.evaluate import make_evaluate_policy  # noqa: E402
from ctc_jax.run.logger import write_json  # noqa: E402
from ctc_jax.saved import load_policy  # noqa: E402
from ctc_jax.run.setup import TIME_OPTIONS  # noqa: E402

RESULTS = pathlib.Path(__file__).resolve().parent.parent / "results"


@dataclasses.dataclass(frozen=True)
class Args:
  env: str = "hopper"
  tag: str = "cpu_budget"
  mode: str = "constrained"
  episodes: int = 16
  """Evaluation episodes per seed and rule."""
  results: pathlib.Path = RESULTS


def load_run(results: pathlib.Path, env: str, tag: str, mode: str) -> tuple[dict, dict, dict]:
  """A ``train_modes.py`` run: its record, its TrainConfig fields (keyword arguments) and its
  saved policy (seeds stacked)."""
  run = json.loads((results / f"run_{env}_{tag}.json").read_text())
  train = TrainConfig.from_json(run["train_config"]).flat()
  return run, train, load_policy(results / f"policy_{env}_{mode}_{tag}.msgpack")


def load_run_dir(run_dir: pathlib.Path) -> tuple[dict, dict, dict]:
  """A ``train.py`` run directory as ``load_run`` gives a committed run: its config.json (with
  ``device`` the card it trained on), its TrainConfig fields and its deployed policy (seeds
  stacked; one seed on an axis of length 1). ValueError where it holds no policy yet."""
  run = saved.load(run_dir)
  record = {**run.record, "device": f"{run.record['derived']['backend']}:{run.record['derived']['device_kind']}"}
  return record, run.config.flat(), run.policy


def run_env(run: dict, env: str, mode: str, physics: str | None = None, **backend):
  """The env a ``train_modes.py`` run trained in, from its record's physics and time options (a
  record from before the time-map option has none: it trained with the linear map). ``physics``
  swaps the physics profile alone (the same time options), to evaluate in another simulator;
  ``backend`` (``backend=``, ``max_worlds=``) picks the MJX implementation (default: MJX's JAX code,
  whatever the run trained with)."""
  recorded = run["args"]
  overrides = {name: recorded[name] for name in TIME_OPTIONS if recorded.get(name) is not None}
  overrides.setdefault("time_map", "linear")
  return envs.make(env, mode=mode, physics=physics or recorded.get("physics", "exact"), **overrides,
                   **backend)


def main(args: Args) -> dict:
  run, train, policy = load_run(args.results, args.env, args.tag, args.mode)
  env = run_env(run, args.env, args.mode)
  seeds = jax.tree.leaves(policy)[0].shape[0]
  keys = jax.random.split(jax.random.PRNGKey(20_000), seeds)
  out = {"env": args.env, "tag": args.tag, "mode": args.mode, "episodes": args.episodes,
         "device": f"{jax.devices()[0].platform}:{jax.devices()[0].device_kind}",
         "target_decision_dt": env.config.target_decision_dt, "rules": {}}
  for rule in EVAL_TIME_ACTIONS:
    for guard in (False, True):
      name = rule + ("+guard" if guard else "")
      # without the guard: λ off (the learned policy alone)
      config = TrainConfig.of(**{**train, "eval_envs": args.episodes, "eval_time_action": rule,
                              "constrained": None if guard else False})
      metrics = jax.device_get(jax.jit(jax.vmap(make_evaluate_policy(config, env)))(policy, keys))
      out["rules"][name] = {k: np.asarray(v).round(5).tolist() for k, v in metrics.items()}
      print(f"{args.env}/{args.tag} {name:15s} return {np.round(metrics['eval_return'], 1)} "
            f"decision_dt {np.round(metrics['eval_decision_dt'], 5)} (Δ = {env.config.target_decision_dt}) "
            f"guarded {np.round(metrics['eval_guard_share'], 3)}", flush=True)
  write_json(args.results / f"eval_rules_{args.env}_{args.tag}.json", out)
  return out


if __name__ == "__main__":
  main(tyro.cli(Args))

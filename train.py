"""Train SAC on a (constrained) CTC-MDP, where the policy also picks each decision's physics timestep.

    python train.py --env ant --num-envs 256                 # GPU-sized defaults, constrained mode
    python train.py --env hopper --mode mdp --total-env-steps 100000
    python train.py --resume runs/hopper-constrained-s0-...  # continue a run bit-for-bit

A run directory holds config.json (the resolved config), metrics.jsonl and TensorBoard scalars,
orbax checkpoints of the whole train state, and curves.png. Work runs in compiled calls of
about --chunk-seconds each; Ctrl-C (or SIGTERM) finishes the call in flight, saves a checkpoint and
exits with code 130 (143; a second signal aborts at once). Bad options are refused with one line and
exit code 2 before anything compiles; a checkpoint that cannot be saved stops the run with one line
and exit code 1.
"""


import dataclasses
import datetime
import json
import math
import os
import pathlib
import shutil
import sys
from typing import Any, Literal, Optional

import jax
import tyro

import envs
from envs import physics as physics_profiles
from envs.config import BACKENDS, MODES
from ctc_jax import checkpoint
from ctc_jax.checkpoint import CheckpointError, SaveError
from ctc_jax.cli import cli
from ctc_jax.config import TrainConfig, json_fields
from ctc_jax.evaluate import make_evaluation_steps
from ctc_jax.logger import CONFIG_FILE
from ctc_jax.runner import Setup, run
from ctc_jax.train import make_train


@dataclasses.dataclass(frozen=True)
class Args:
  """Train SAC on a CTC-MDP; writes config.json, metrics.jsonl, TensorBoard scalars, orbax
  checkpoints and curves.png in a run directory. The learner options are TrainConfig's."""

  env: str = "hopper"
  """Task: hopper, walker2d or ant (Gymnasium's -v5 tasks ported to MJX)."""
  mode: Literal[MODES] = "constrained"
  """mdp: fixed δ_ori (the standard MDP); ctc: learned δ, unconstrained; constrained: learned δ
  with a Lagrange multiplier λ holding the mean decision time at >= Δ."""
  physics: str = "auto"
  """Physics profile (envs.physics): exact keeps Gymnasium's solver options; fast caps the solver;
  auto runs exact on a CPU, and on a GPU the env's profile in envs.physics.AUTO_ON_ACCELERATOR
  (fast where its policies passed the transfer check). config.json records the profile run."""
  backend: Literal[BACKENDS] = "jax"
  """MJX implementation: jax (MJX's own, float32 or float64) or warp (MuJoCo Warp's kernels,
  float32 only; needs the optional warp-lang: pip install -e ".[warp]")."""
  target_decision_dt: Optional[float] = None
  """Target mean decision time Δ = n·δ (s) of the constrained mode; None: the task's Table 3
  value. Give this or --decisions-per-episode, not both."""
  decisions_per_episode: Optional[float] = None
  """Decision budget D per full episode instead of Δ: sets Δ = episode_seconds / D."""
  sim_dt_min: Optional[float] = None
  """Smallest physics timestep δ_min (s) the policy may pick; None: Table 3."""
  sim_dt_max: Optional[float] = None
  """Largest physics timestep δ_max (s) the policy may pick; None: Table 3."""
  episode_seconds: Optional[float] = None
  """Physical episode duration H (s) before truncation; None: Table 3."""
  time_map: tyro.conf.Suppress[Literal["log", "linear"]] = "log"
  """Time action -> δ: log (centred so the untrained policy takes decisions of Δ) or linear (the
  paper's affine map, whose midpoint is (δ_min + δ_max)/2); set by --recipe."""
  train: tyro.conf.OmitArgPrefixes[TrainConfig] = dataclasses.field(default_factory=TrainConfig)
  num_seeds: int = 1
  """Seeds trained together in one vmapped run: seed i starts as a one-seed run with --seed
  SEED + i would; every train and eval record is logged per seed (its "seed" field)."""
  max_minutes: Optional[float] = None
  """Wall-clock budget of the training loop (compilation excluded): the run stops after the chunk
  that crosses it, evaluates, saves a checkpoint and exits 0 (the event says so)."""
  eval_every_env_steps: Optional[int] = None
  """Evaluate the deterministic policy every this many env steps (rounded up to whole iterations),
  and at the start and end of the run; None: a tenth of the budget; 0: never (nothing compiled for it)."""
  chunk_seconds: float = 5.0
  """Wall-clock seconds one compiled call should take: the host runs each chunk of
  --iterations-per-chunk iterations (the unit of --checkpoint-every) in calls
  sized from the measured time per iteration, and evaluations in segments sized the same way, so
  progress shows and Ctrl-C acts within about this long. Results do not depend on it. 0: one call
  per chunk, one per evaluation."""
  checkpoint_every: int = 5
  """Save a checkpoint every this many chunks (the end of the run and Ctrl-C always save)."""
  keep_checkpoints: int = 3
  """Number of latest checkpoints kept."""
  log_dir: str = "runs"
  """Parent of new run directories."""
  run_name: Optional[str] = None
  """Name of the run directory under --log-dir; None: <env>-<mode>-s<seed>-<date>-<time>."""
  resume: Optional[str] = None
  """Continue the run in this directory from its latest checkpoint; its config.json supplies
  every default, and options given here override them (if compatible with the checkpoint)."""
  progress: bool = True
  """Show a progress bar (stderr)."""
  compile_cache: Optional[str] = None
  """Directory of jax's persistent compilation cache: a run whose programs were compiled before
  (same options and shapes, jax and device) loads them instead of compiling them again. None:
  jax's own setting where one is made ($JAX_COMPILATION_CACHE_DIR), else ~/.cache/ctc-jax/jax;
  "none": no cache."""
  preset: Optional[str] = None
  """Named defaults for a scale (``cpu``: Hopper in about 5 minutes on a 2-core CPU); options given
  beside it override the preset's values."""
  recipe: str = "sac"
  """The learner's method: ``sac`` (SAC's hyperparameters, a log time map, the dual on the decisions
  collected, the pooled training guard) or ``paper`` (the paper's: a linear time map, Eq. 14's
  estimate from the replay batch, no training guard). Options given beside it override it."""


# -- parsing -------------------------------------------------------------------------------------


PRESETS: dict[str, dict[str, Any]] = {
    # About 5 minutes of Hopper on a 2-core CPU: small nets, a short budget, frequent evaluation.
    "cpu": {"eval_every_env_steps": 16_000, "train": dict(
        num_envs=32, total_env_steps=96_000, iterations_per_chunk=250, updates_per_step=8,
        learning_starts=5000, buffer_size=100_000, actor_hidden=(128, 128), critic_hidden=(128, 128),
        eval_envs=8)},
}


def _option(argv: list[str], name: str) -> Optional[str]:
  for i, arg in enumerate(argv):
    if arg == name and i + 1 < len(argv):
      return argv[i + 1]
    if arg.startswith(name + "="):
      return arg.split("=", 1)[1]
  return None


def _resume_dir(argv: list[str]) -> Optional[str]:
  return _option(argv, "--resume")


RECIPES: dict[str, dict[str, Any]] = {
    "sac": {},
    # The paper's method where we resolved it otherwise (SPEC.md): its time map, Eq. 14's estimate
    # of the mean decision time from the replay batch, and decisions taken as the policy picks them.
    "paper": {"time_map": "linear", "train": dict(dual_estimator="policy", train_budget_guard="off")},
}


def _with_defaults(args: "Args", values: dict[str, Any]) -> "Args":
  """``args`` with the options of a preset or recipe (``values``, ``train`` for TrainConfig's)."""
  return dataclasses.replace(args, **{k: v for k, v in values.items() if k != "train"},
                             train=dataclasses.replace(args.train, **values.get("train", {})))


def _named_defaults(argv: list[str]) -> Optional["Args"]:
  """The defaults ``--preset`` and ``--recipe`` give (the preset's scale, then the recipe's
  method), or None where neither is given."""
  preset, recipe = _option(argv, "--preset"), _option(argv, "--recipe")
  if preset is None and recipe is None:
    return None
  args = Args()
  if preset is not None:
    if preset not in PRESETS:
      raise ValueError(f"unknown preset {preset!r}; known: {', '.join(PRESETS)}")
    args = dataclasses.replace(_with_defaults(args, PRESETS[preset]), preset=preset)
  if recipe is not None:
    if recipe not in RECIPES:
      raise ValueError(f"unknown recipe {recipe!r}; known: {', '.join(RECIPES)}")
    args = dataclasses.replace(_with_defaults(args, RECIPES[recipe]), recipe=recipe)
  return args


def _args_from_json(tree: dict[str, Any]) -> Args:
  return Args(**{**json_fields(Args, tree), "train": TrainConfig(**json_fields(TrainConfig, tree["train"]))})


def parse_args(argv: list[str]) -> Args:
  """tyro over ``Args``; with ``--resume RUN_DIR`` the run's stored options are the defaults, with
  ``--preset NAME`` the preset's and with ``--recipe NAME`` the recipe's."""
  default = _named_defaults(argv)
  resume = _resume_dir(argv)
  if resume is not None:
    path = pathlib.Path(resume) / CONFIG_FILE
    try:
      default = dataclasses.replace(_args_from_json(json.loads(path.read_text())["args"]),
                                    resume=resume)
    except (OSError, KeyError, TypeError, json.JSONDecodeError) as e:
      raise ValueError(f"cannot resume {resume}: no readable {CONFIG_FILE} ({e})") from None
    # Δ and a decision budget are two spellings of one option: the one given replaces the stored
    # one (and the checkpoint then refuses a changed Δ, naming it).
    for given, stored in (("--target-decision-dt", "decisions_per_episode"),
                          ("--decisions-per-episode", "target_decision_dt")):
      if _option(argv, given) is not None:
        default = dataclasses.replace(default, **{stored: None})
  return cli(Args, args=argv, default=default, description=__doc__)


# -- validation (nothing here compiles) -----------------------------------------------------------


TIME_OPTIONS = ("sim_dt_min", "sim_dt_max", "episode_seconds", "target_decision_dt", "time_map",
                "decisions_per_episode")


def env_overrides(args: Args) -> dict[str, Any]:
  """EnvConfig overrides from the time options (envs.make turns a decision budget D into Δ)."""
  return {name: getattr(args, name) for name in TIME_OPTIONS if getattr(args, name) is not None}


def warp_sizes(args: Args) -> dict[str, Any]:
  """``max_worlds`` for the warp backend: its one contact list must hold every world stepped at
  once (seeds x the larger of the training and evaluation batches)."""
  if args.backend != "warp":
    return {}
  return {"max_worlds": args.num_seeds * max(args.train.num_envs, args.train.eval_envs)}


def _run_dir(args: Args) -> pathlib.Path:
  if args.resume is not None:
    return pathlib.Path(args.resume)
  name = args.run_name or (f"{args.env}-{args.mode}-s{args.train.seed}-"
                           f"{datetime.datetime.now():%Y%m%d-%H%M%S}")
  return pathlib.Path(args.log_dir) / name


DEFAULT_COMPILE_CACHE = "~/.cache/ctc-jax/jax"


def compile_cache_dir(args: Args, configured: Optional[str]) -> Optional[str]:
  """The persistent compilation cache a run uses, or None for none: ``--compile-cache``, else the
  directory jax is ``configured`` with (its environment variable, or a caller's setting), else
  the default."""
  path = args.compile_cache or configured or DEFAULT_COMPILE_CACHE
  return None if path.lower() == "none" else os.path.expanduser(path)


def _check_writable(cache: str) -> None:
  """Refuses a compilation cache that cannot be written (jax would only warn at every program)."""
  try:
    os.makedirs(cache, exist_ok=True)
  except OSError as e:
    raise ValueError(f"compile_cache: cannot create {cache} ({e.strerror}); "
                     "pass --compile-cache none to run without one") from None
  if not os.access(cache, os.W_OK):
    raise ValueError(f"compile_cache: {cache} is not writable; pass --compile-cache none to run without one")


def _writable_ancestor(path: pathlib.Path) -> pathlib.Path:
  """The nearest existing directory at or above ``path``, where the run directory will be made;
  ValueError if a file stands in the way or the directory cannot be written."""
  for parent in (path, *path.parents):
    if parent.exists():
      if not parent.is_dir():
        raise ValueError(f"log_dir: {parent} is a file, not a directory; choose another --log-dir")
      if not os.access(parent, os.W_OK | os.X_OK):
        raise ValueError(f"log_dir: {parent} is not writable; choose another --log-dir")
      return parent
  raise ValueError(f"log_dir: no directory above {path}")


def _check_disk_space(run_dir: pathlib.Path, init, num_seeds: int) -> None:
  """Refuses a run whose directory has no room for two checkpoints of its train state (the one
  being written and the last good one)."""
  state_bytes = num_seeds * sum(leaf.size * leaf.dtype.itemsize for leaf in
                                jax.tree.leaves(jax.eval_shape(init, jax.random.PRNGKey(0))))
  free = shutil.disk_usage(_writable_ancestor(run_dir)).free
  if free < 2 * state_bytes:
    raise ValueError(f"log_dir: {free / 2**20:.0f} MiB free under {run_dir}, two checkpoints of this "
                     f"run need {2 * state_bytes / 2**20:.0f} MiB; free space, choose another --log-dir "
                     f"or lower --buffer-size")


def prepare(args: Args) -> Setup:
  """Builds and validates env, config and run directory (a ``ctc_jax.runner.Setup``); raises
  ValueError on bad input."""

  if args.checkpoint_every < 0:
    raise ValueError(f"checkpoint_every must be >= 0, got {args.checkpoint_every}")
  if not (math.isfinite(args.chunk_seconds) and args.chunk_seconds >= 0):
    raise ValueError(f"chunk_seconds must be a finite number >= 0, got {args.chunk_seconds}")
  if args.eval_every_env_steps is not None and args.eval_every_env_steps < 0:
    raise ValueError(f"eval_every_env_steps must be >= 0 (0: never), got {args.eval_every_env_steps}")
  if args.keep_checkpoints < 1:
    raise ValueError(f"keep_checkpoints must be >= 1, got {args.keep_checkpoints}")
  if args.num_seeds < 1:
    raise ValueError(f"num_seeds must be >= 1, got {args.num_seeds}")
  if args.backend == "warp" and args.num_seeds > 1:
    raise ValueError("backend 'warp' trains one seed per run: MJX 3.17's Warp bridge fails on a vmap "
                     "of seeds around the envs' own; run the seeds as separate runs, or use backend 'jax'")
  if args.max_minutes is not None and not (math.isfinite(args.max_minutes) and args.max_minutes > 0):
    raise ValueError(f"max_minutes must be a finite number > 0, got {args.max_minutes}")
  args = dataclasses.replace(args, physics=physics_profiles.resolve(args.env, args.physics,
                                                                     jax.default_backend()))
  env = envs.make(args.env, mode=args.mode, physics=args.physics, backend=args.backend,
                  **warp_sizes(args), **env_overrides(args))
  config = args.train.validate(jax.device_count())
  init, train_chunk, _ = make_train(config, env)
  if config.learning_starts >= config.trained_env_steps:
    raise ValueError(f"learning_starts={config.learning_starts} is not below the budget of "
                     f"{config.trained_env_steps} env steps: no gradient step would run")
  evaluation = make_evaluation_steps(config, env)

  run_dir = _run_dir(args)
  resuming = args.resume is not None
  if resuming:
    ckpt = checkpoint.Checkpointer(run_dir / "checkpoints", checkpoint.resolved_config(config, env, args.num_seeds))
    try:
      ckpt.check()
    except checkpoint.CheckpointError:
      raise
    except Exception:  # noqa: BLE001 - an unreadable newest config: restore falls back past it
      pass
    finally:
      ckpt.close()
  elif run_dir.exists() and any(run_dir.iterdir()):
    raise ValueError(f"run directory {run_dir} already exists; pass --resume {run_dir} to continue it")
  _check_disk_space(run_dir, init, args.num_seeds)

  steps_per_chunk = config.num_envs * config.iterations_per_chunk
  if args.eval_every_env_steps is None:  # ten evaluations after the untrained policy's
    eval_every = max(1, config.iterations // 10)
  else:
    eval_every = math.ceil(args.eval_every_env_steps / config.num_envs)
  return Setup(args=args, env=env, config=config, run_dir=run_dir, resuming=resuming,
               steps_per_chunk=steps_per_chunk, eval_every_iterations=eval_every,
               make_fns=(init, train_chunk, evaluation), num_seeds=args.num_seeds,
               max_seconds=None if args.max_minutes is None else 60.0 * args.max_minutes)


def main(argv: Optional[list[str]] = None) -> int:
  argv = sys.argv[1:] if argv is None else argv
  try:
    args = parse_args(argv)
    cache = compile_cache_dir(args, jax.config.jax_compilation_cache_dir)
    if cache is not None:
      _check_writable(cache)
    # before anything compiles: jax decides at its first compile whether a cache is used
    jax.config.update("jax_compilation_cache_dir", cache)
    setup = prepare(args)
  except ValueError as e:
    print(f"train.py: error: {e}", file=sys.stderr)
    return 2
  print(f"run dir: {setup.run_dir}", flush=True)
  try:
    return run(setup)
  except SaveError as e:  # the run stopped at once; what it had saved before is intact
    print(f"train.py: error: {e}", file=sys.stderr)
    return 1
  except CheckpointError as e:  # e.g. --resume where no checkpoint restores: nothing was written
    print(f"train.py: error: {e}", file=sys.stderr)
    return 2
  except KeyboardInterrupt:
    print("aborted (second Ctrl-C); earlier checkpoints are intact", file=sys.stderr)
    return 130


if __name__ == "__main__":
  sys.exit(main())

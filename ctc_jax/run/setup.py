"""Everything ``train.py`` checks and builds before a run starts, with nothing compiled: the env,
the learner's functions, the run directory, the compilation cache and the disk space
(``prepare``, which raises ValueError on bad input)."""

from __future__ import annotations

import dataclasses
import functools
import datetime
import os
import pathlib
import shutil
from typing import TYPE_CHECKING, Any, Optional

import jax

import envs
from envs import physics as physics_profiles
from ctc_jax.run import checkpoint
from ctc_jax.run.config import RunConfig
from ctc_jax.evaluate import make_evaluation_steps
from ctc_jax.sac.config import TrainConfig
from ctc_jax.spec import EnvSpec
from ctc_jax.sac.train import make_train

if TYPE_CHECKING:
  from ctc_jax.cli import Args


@dataclasses.dataclass
class Setup:
  """Everything the loop needs, resolved and validated."""
  args: Any  # train.py's Args: the command-line options, as config.json records them
  env: Any
  config: TrainConfig
  run_dir: pathlib.Path
  resuming: bool
  steps_per_chunk: int
  eval_every_iterations: int
  """Iterations between evaluations (at multiples of it, whatever the chunk length); 0: none."""
  make_fns: tuple  # (init, train_chunk, EvaluationSteps), unjitted
  num_seeds: int = 1
  donate_state: bool = True  # each chunk call updates the train state in place (False: copies it, replay included)

  @functools.cached_property
  def spec(self) -> EnvSpec:
    """What the learner knows of the env under this config (resolved once)."""
    return EnvSpec.of(self.config, self.env)

  @property
  def run(self) -> RunConfig:
    """The host loop's settings (the runner reads nothing else of the options)."""
    return self.args.run


def resolved(setup: Setup) -> dict[str, Any]:
  """config.json: the CLI options, the resolved EnvConfig and TrainConfig, derived values."""
  env, config = setup.env, setup.config
  return {
      "env": env.name,
      "env_config": dataclasses.asdict(env.config),
      "train": dataclasses.asdict(config),
      "args": dataclasses.asdict(setup.args),
      "derived": {
          "steps_per_chunk": setup.steps_per_chunk, "num_chunks": config.num_chunks,
          "num_seeds": setup.num_seeds,
          "eval_every_iterations": setup.eval_every_iterations,
          "target_entropy": setup.spec.target_entropy,
          "decision_dt_ori": env.config.decision_dt_ori, "action_size": env.action_size,
          "observation_size": env.observation_size, "devices": jax.device_count(),
          "backend": jax.default_backend(), "device_kind": jax.devices()[0].device_kind,
          "update_passes": config.impl.resolved_update_passes(jax.default_backend()),
          "env_chunk": setup.spec.env_chunk,
          "jax": jax.__version__,
      },
  }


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
  name = args.run.run_name or (f"{args.env}-{args.mode}-s{args.train.seed}-"
                           f"{datetime.datetime.now():%Y%m%d-%H%M%S}")
  return pathlib.Path(args.run.log_dir) / name


DEFAULT_COMPILE_CACHE = "~/.cache/ctc-jax/jax"


def compile_cache_dir(args: Args, configured: Optional[str]) -> Optional[str]:
  """The persistent compilation cache a run uses, or None for none: ``--compile-cache``, else the
  directory jax is ``configured`` with (its environment variable, or a caller's setting), else
  the default."""
  path = args.compile_cache or configured or DEFAULT_COMPILE_CACHE
  return None if path.lower() == "none" else os.path.expanduser(path)


def check_cache_writable(cache: str) -> None:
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
  """Builds and validates env, config and run directory (a ``Setup``); raises
  ValueError on bad input."""

  args.run.validate()
  if args.num_seeds < 1:
    raise ValueError(f"num_seeds must be >= 1, got {args.num_seeds}")
  if args.backend == "warp" and args.num_seeds > 1:
    raise ValueError("backend 'warp' trains one seed per run: MJX 3.17's Warp bridge fails on a vmap "
                     "of seeds around the envs' own; run the seeds as separate runs, or use backend 'jax'")
  args = dataclasses.replace(args, physics=physics_profiles.resolve(args.env, args.physics,
                                                                     jax.default_backend()))
  env = envs.make(args.env, mode=args.mode, physics=args.physics, backend=args.backend,
                  **warp_sizes(args), **env_overrides(args))
  config = args.train.validate(jax.device_count())
  init, train_chunk, _ = make_train(config, env)
  if config.sac.learning_starts >= config.trained_env_steps:
    raise ValueError(f"learning_starts={config.sac.learning_starts} is not below the budget of "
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
  eval_every = args.run.eval_every_iterations(config.num_envs, config.iterations)
  return Setup(args=args, env=env, config=config, run_dir=run_dir, resuming=resuming,
               steps_per_chunk=steps_per_chunk, eval_every_iterations=eval_every,
               make_fns=(init, train_chunk, evaluation), num_seeds=args.num_seeds)



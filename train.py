"""Train SAC on a (constrained) CTC-MDP, where the policy also picks each decision's physics timestep.

    python train.py --env ant --num-envs 256                 # GPU-sized defaults, constrained mode
    python train.py --env hopper --mode mdp --total-env-steps 100000
    python train.py --resume runs/hopper-constrained-s0-...  # continue a run bit-for-bit

A run directory holds config.json (the resolved config), metrics.jsonl and TensorBoard scalars,
orbax checkpoints of the whole train state, and curves.png. Ctrl-C finishes the chunk in flight,
saves a checkpoint and exits with code 130 (a second Ctrl-C aborts at once). Bad options are
refused with one line and exit code 2 before anything compiles.
"""


import dataclasses
import datetime
import json
import math
import pathlib
import signal
import sys
import time
from typing import Any, Literal, Optional

import tyro

from ctc_jax.config import TrainConfig


@dataclasses.dataclass(frozen=True)
class Args:
  """Train SAC on a CTC-MDP; writes config.json, metrics.jsonl, TensorBoard scalars, orbax
  checkpoints and curves.png in a run directory. The learner options are TrainConfig's."""

  env: str = "hopper"
  """Task: hopper, walker2d or ant (Gymnasium's -v5 tasks ported to MJX)."""
  mode: Literal["mdp", "ctc", "constrained"] = "constrained"
  """mdp: fixed δ_ori (the standard MDP); ctc: learned δ, unconstrained; constrained: learned δ
  with a Lagrange multiplier λ holding the mean decision time at >= Δ."""
  physics: str = "exact"
  """Physics profile (envs.physics); exact keeps Gymnasium's solver options."""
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
  time_map: Literal["log", "linear"] = "log"
  """Time action -> δ: log (centred so the untrained policy takes decisions of Δ) or linear (the
  paper's affine map, whose midpoint is (δ_min + δ_max)/2)."""
  train: tyro.conf.OmitArgPrefixes[TrainConfig] = dataclasses.field(default_factory=TrainConfig)
  eval_every: int = 1
  """Evaluate the deterministic policy every this many chunks, and at the start and end of the
  run (0: never, which also skips compiling the evaluation)."""
  eval_every_env_steps: Optional[int] = None
  """Evaluate every this many env steps instead of --eval-every (rounded up to whole chunks)."""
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
  preset: Optional[str] = None
  """Named defaults for a scale (``cpu``: Hopper in about 5 minutes on a 2-core CPU); options given
  beside it override the preset's values."""


# -- parsing -------------------------------------------------------------------------------------


PRESETS: dict[str, dict[str, Any]] = {
    # About 5 minutes of Hopper on a 2-core CPU: small nets, a short budget, frequent evaluation.
    "cpu": {"eval_every": 2, "train": dict(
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


def _preset_args(name: str) -> "Args":
  if name not in PRESETS:
    raise ValueError(f"unknown preset {name!r}; known: {', '.join(PRESETS)}")
  preset = PRESETS[name]
  return Args(**{k: v for k, v in preset.items() if k != "train"}, preset=name,
              train=TrainConfig(**preset.get("train", {})))


def _args_from_json(tree: dict[str, Any]) -> Args:
  def fields(cls, values):
    names = {f.name for f in dataclasses.fields(cls)}
    return {k: tuple(v) if isinstance(v, list) else v for k, v in values.items() if k in names}
  return Args(**{**fields(Args, tree), "train": TrainConfig(**fields(TrainConfig, tree["train"]))})


def parse_args(argv: list[str]) -> Args:
  """tyro over ``Args``; with ``--resume RUN_DIR`` the run's stored options are the defaults, with
  ``--preset NAME`` the preset's."""
  default = None
  preset = _option(argv, "--preset")
  if preset is not None:
    default = _preset_args(preset)
  resume = _resume_dir(argv)
  if resume is not None:
    from ctc_jax.logger import CONFIG_FILE
    path = pathlib.Path(resume) / CONFIG_FILE
    try:
      default = dataclasses.replace(_args_from_json(json.loads(path.read_text())["args"]),
                                    resume=resume)
    except (OSError, KeyError, TypeError, json.JSONDecodeError) as e:
      raise ValueError(f"cannot resume {resume}: no readable {CONFIG_FILE} ({e})") from None
  return tyro.cli(Args, args=argv, default=default, description=__doc__)


# -- validation (nothing here compiles) -----------------------------------------------------------


@dataclasses.dataclass
class Setup:
  """Everything the loop needs, resolved and validated."""
  args: Args
  env: Any
  config: TrainConfig
  run_dir: pathlib.Path
  resuming: bool
  steps_per_chunk: int
  eval_every_chunks: int
  make_fns: tuple  # (init, train_chunk, evaluate), unjitted


def env_overrides(args: Args) -> dict[str, Any]:
  """EnvConfig overrides from the time options (Δ directly or from a decision budget D)."""
  import envs
  if args.target_decision_dt is not None and args.decisions_per_episode is not None:
    raise ValueError("give --target-decision-dt or --decisions-per-episode, not both")
  overrides = {name: getattr(args, name) for name in
               ("sim_dt_min", "sim_dt_max", "episode_seconds", "target_decision_dt", "time_map")
               if getattr(args, name) is not None}
  if args.decisions_per_episode is not None:
    if not (math.isfinite(args.decisions_per_episode) and args.decisions_per_episode > 0):
      raise ValueError(f"decisions_per_episode must be > 0, got {args.decisions_per_episode}")
    seconds = args.episode_seconds or envs.default_config(args.env).episode_seconds
    overrides["target_decision_dt"] = seconds / args.decisions_per_episode
  return overrides


def _run_dir(args: Args) -> pathlib.Path:
  if args.resume is not None:
    return pathlib.Path(args.resume)
  name = args.run_name or (f"{args.env}-{args.mode}-s{args.train.seed}-"
                           f"{datetime.datetime.now():%Y%m%d-%H%M%S}")
  return pathlib.Path(args.log_dir) / name


def prepare(args: Args) -> Setup:
  """Builds and validates env, config and run directory; raises ValueError on bad input."""
  import jax
  import envs
  from ctc_jax import checkpoint
  from ctc_jax.evaluate import make_evaluate
  from ctc_jax.train import make_train

  for name in ("eval_every", "checkpoint_every"):
    if getattr(args, name) < 0:
      raise ValueError(f"{name} must be >= 0, got {getattr(args, name)}")
  if args.eval_every_env_steps is not None and args.eval_every_env_steps < 1:
    raise ValueError(f"eval_every_env_steps must be >= 1, got {args.eval_every_env_steps}")
  if args.keep_checkpoints < 1:
    raise ValueError(f"keep_checkpoints must be >= 1, got {args.keep_checkpoints}")
  env = envs.make(args.env, mode=args.mode, physics=args.physics, **env_overrides(args))
  config = args.train.validate(jax.device_count())
  init, train_chunk, _ = make_train(config, env)
  evaluate = make_evaluate(config, env)

  run_dir = _run_dir(args)
  resuming = args.resume is not None
  if resuming:
    ckpt = checkpoint.Checkpointer(run_dir / "checkpoints", checkpoint.resolved_config(config, env))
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

  steps_per_chunk = config.num_envs * config.iterations_per_chunk
  eval_every = args.eval_every
  if args.eval_every_env_steps is not None:
    eval_every = max(1, math.ceil(args.eval_every_env_steps / steps_per_chunk))
  return Setup(args=args, env=env, config=config, run_dir=run_dir, resuming=resuming,
               steps_per_chunk=steps_per_chunk, eval_every_chunks=eval_every,
               make_fns=(init, train_chunk, evaluate))


def resolved(setup: Setup) -> dict[str, Any]:
  """config.json: the CLI options, the resolved EnvConfig and TrainConfig, derived values."""
  import jax
  env, config = setup.env, setup.config
  return {
      "env": env.name,
      "env_config": dataclasses.asdict(env.config),
      "train": dataclasses.asdict(config),
      "args": dataclasses.asdict(setup.args),
      "derived": {
          "steps_per_chunk": setup.steps_per_chunk, "num_chunks": config.num_chunks,
          "eval_every_chunks": setup.eval_every_chunks,
          "target_entropy": config.resolved_target_entropy(env.action_size, env.config.learns_dt),
          "decision_dt_ori": env.config.decision_dt_ori, "action_size": env.action_size,
          "observation_size": env.observation_size, "devices": jax.device_count(),
          "backend": jax.default_backend(), "jax": jax.__version__,
      },
  }


# -- the loop ------------------------------------------------------------------------------------


class Interrupts:
  """First SIGINT: finish the chunk in flight, then stop (checkpoint, exit 130). Second: abort."""

  def __init__(self):
    self.requested = False

  def _handle(self, signum, frame):
    if self.requested:
      raise KeyboardInterrupt
    self.requested = True
    print("\ninterrupt: stopping after the chunk in flight (Ctrl-C again to abort)",
          file=sys.stderr, flush=True)

  def __enter__(self) -> "Interrupts":
    self._previous = signal.signal(signal.SIGINT, self._handle)
    return self

  def __exit__(self, *exc) -> None:
    signal.signal(signal.SIGINT, self._previous)


def _fmt(value, spec: str) -> str:
  return "-" if value is None or (isinstance(value, float) and not math.isfinite(value)) \
      else format(value, spec)


class Runner:
  """The host loop: compiled chunks, logging, evaluation, checkpoints, progress."""

  def __init__(self, setup: Setup):
    import jax
    from ctc_jax import checkpoint
    from ctc_jax.logger import RunLogger
    self.setup, self.config = setup, setup.config
    init, train_chunk, evaluate = setup.make_fns
    self.traces = 0

    def counted_chunk(state):
      self.traces += 1  # runs only while tracing: counts compilations of train_chunk
      return train_chunk(state)

    self.init = jax.jit(init)
    self.chunk = jax.jit(counted_chunk)
    self.evaluate = jax.jit(evaluate)
    self.eval_key = jax.random.fold_in(jax.random.PRNGKey(self.config.seed), 0xE7A1)
    self.ckpt = checkpoint.Checkpointer(setup.run_dir / "checkpoints",
                                        checkpoint.resolved_config(self.config, setup.env),
                                        keep=setup.args.keep_checkpoints)
    self.resume_step = self.ckpt.latest_step() if setup.resuming else None
    self.logger = RunLogger(setup.run_dir, resolved(setup), resume_step=self.resume_step)
    self.last_eval: dict[str, float] = {}

  def initial_state(self):
    import jax
    state = self.init(jax.random.PRNGKey(self.config.seed))
    if self.setup.resuming:
      state, step = self.ckpt.restore_newest_readable(state)
      if step != self.resume_step:  # fell back past an unreadable newer checkpoint
        from ctc_jax.logger import RunLogger
        self.logger.close()
        self.logger = RunLogger(self.setup.run_dir, resolved(self.setup), resume_step=step)
        self.resume_step = step
    return state

  def run_eval(self, state, env_steps: int) -> None:
    import jax
    key = jax.random.fold_in(self.eval_key, env_steps)
    metrics = jax.device_get(self.evaluate(state, key))
    self.last_eval = self.logger.log("eval", env_steps, metrics)

  def loop(self, state, interrupts: Interrupts, bar):
    import jax
    cfg, setup = self.config, self.setup
    total = cfg.num_chunks * setup.steps_per_chunk
    while int(state.env_steps) + setup.steps_per_chunk <= total and not interrupts.requested:
      start = time.perf_counter()
      state, metrics = self.chunk(state)
      metrics = jax.device_get(metrics)
      seconds = time.perf_counter() - start
      env_steps = int(metrics["env_steps"])
      record = self.logger.log("train", env_steps, {
          **metrics, "chunk_seconds": seconds, "steps_per_second": setup.steps_per_chunk / seconds})
      chunk_index = env_steps // setup.steps_per_chunk
      if setup.eval_every_chunks and chunk_index % setup.eval_every_chunks == 0:
        self.run_eval(state, env_steps)
      if setup.args.checkpoint_every and chunk_index % setup.args.checkpoint_every == 0:
        self.ckpt.save(state)
      bar.update(setup.steps_per_chunk)
      bar.set_postfix_str(
          f"eval_ret={_fmt(self.last_eval.get('eval_return'), '.1f')} "
          f"ret={_fmt(record.get('episode_return'), '.1f')} "
          f"dt={_fmt(record.get('decision_dt'), '.4f')}s λ={_fmt(record.get('lam'), '.3g')}",
          refresh=True)
    return state

  def close(self) -> None:
    self.logger.close()
    self.ckpt.close()  # waits for saves in flight: they complete (atomically) or never appear


def run(setup: Setup) -> int:
  """Trains to the budget (or a Ctrl-C); returns the exit code."""
  from tqdm import tqdm
  from ctc_jax.plot import plot_run
  runner = Runner(setup)
  cfg = setup.config
  total = cfg.num_chunks * setup.steps_per_chunk
  try:
    with Interrupts() as interrupts:
      state = runner.initial_state()
      start_step = int(state.env_steps)
      if setup.resuming:
        print(f"resuming from env step {start_step} (checkpoint {runner.resume_step})", flush=True)
      elif setup.eval_every_chunks:
        runner.run_eval(state, start_step)  # the untrained policy: the curve's starting point
      with tqdm(total=total, initial=min(start_step, total), unit="step", unit_scale=True,
                dynamic_ncols=True, disable=not setup.args.progress, smoothing=0.3) as bar:
        state = runner.loop(state, interrupts, bar)
      env_steps = int(state.env_steps)
      if setup.eval_every_chunks and not interrupts.requested \
          and runner.last_eval.get("env_steps") != env_steps:
        runner.run_eval(state, env_steps)
      saved = runner.ckpt.save(state, wait=True)
      runner.logger.log("event", env_steps, {
          "event": "interrupted" if interrupts.requested else "finished",
          "checkpoint_step": saved, "train_chunk_traces": runner.traces})
  except BaseException as e:  # noqa: BLE001 - record why the run stopped, then re-raise
    try:
      runner.logger.log("event", -1, {"event": "error", "error": f"{type(e).__name__}: {e}"})
    except Exception:  # noqa: BLE001 - never mask the original error
      pass
    raise
  finally:
    runner.close()
  try:
    plot_run(setup.run_dir)
  except Exception as e:  # noqa: BLE001 - the run itself is done and saved
    print(f"warning: could not draw curves.png: {e}", file=sys.stderr)
  if runner.traces > 1:
    print(f"warning: train_chunk was traced {runner.traces} times (expected 1)", file=sys.stderr)
  ev = runner.last_eval
  print(f"{'interrupted' if interrupts.requested else 'done'}: {env_steps} env steps, last "
        f"eval return {_fmt(ev.get('eval_return'), '.2f')}, decisions/episode "
        f"{_fmt(ev.get('eval_decisions'), '.1f')}, mean decision time "
        f"{_fmt(ev.get('eval_decision_dt'), '.4f')} s; checkpoint {saved} in {setup.run_dir}",
        flush=True)
  if interrupts.requested:
    print(f"resume with: python train.py --resume {setup.run_dir}", flush=True)
    return 130
  return 0


def main(argv: Optional[list[str]] = None) -> int:
  argv = sys.argv[1:] if argv is None else argv
  try:
    setup = prepare(parse_args(argv))
  except ValueError as e:
    print(f"train.py: error: {e}", file=sys.stderr)
    return 2
  print(f"run dir: {setup.run_dir}", flush=True)
  from ctc_jax.checkpoint import CheckpointError
  try:
    return run(setup)
  except CheckpointError as e:  # e.g. --resume where no checkpoint restores: already logged
    print(f"train.py: error: {e}", file=sys.stderr)
    return 2
  except KeyboardInterrupt:
    print("aborted (second Ctrl-C); earlier checkpoints are intact", file=sys.stderr)
    return 130


if __name__ == "__main__":
  sys.exit(main())

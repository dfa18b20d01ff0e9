"""The command line of ``python train.py`` (and ``ctc-train``): its options (``Args``), presets and
recipes, parsing (``parse_args``) and ``main``; and ``cli``, tyro over a dataclass with each
option's help its docstring as flowing text, which the experiment scripts use too.

From an attribute docstring itself tyro 1.0 keeps every line break of an indented docstring (it
joins lines before removing their indent), so the help column comes out ragged at any terminal
width. ``help`` in a field's metadata is used as given, so this hands tyro the docstring there.
"""

from __future__ import annotations

import os

# XLA's C++ code logs every long compile as an error ("slow_operation_alarm ... Very slow
# compile?"), which on a 2-core CPU reads as a failure; a run shows none of XLA's C++ logs (its
# failures reach Python as exceptions). It takes effect only before jax is first imported, so it
# comes first; set TF_CPP_MIN_LOG_LEVEL yourself to see them.
os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "3")

import ast  # noqa: E402
import contextlib
import dataclasses
import functools
import inspect
import io
import json
import pathlib
import sys
import textwrap
import types
import typing
from typing import Annotated, Any, Literal, Optional


import jax
import tyro

from envs.config import BACKENDS, MODES
from ctc_jax.run import setup as run_setup
from ctc_jax.run.checkpoint import CheckpointError, SaveError
from ctc_jax.run.config import RunConfig
from ctc_jax.sac.config import FLAT_GROUP, MaybeFloat, MaybeStr, TrainConfig, json_fields
from ctc_jax.run.logger import CONFIG_FILE
from ctc_jax.run.runner import run


@functools.cache  # once per class and process: a class's source does not change
def flowing_help(cls: type) -> type:
  """``cls`` with every field's docstring, and those of the dataclasses its fields hold, as the
  field's ``help``: paragraphs kept, lines joined, RST's double backticks single. Returns ``cls``."""
  try:
    body = ast.parse(textwrap.dedent(inspect.getsource(cls))).body[0].body
  except (OSError, TypeError):  # no source to read (a frozen install): tyro's own help stays
    return cls
  for node, doc in zip(body, body[1:]):
    if (isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name)
        and isinstance(doc, ast.Expr) and isinstance(doc.value, ast.Constant)
        and isinstance(doc.value.value, str) and node.target.id in cls.__dataclass_fields__):
      field = cls.__dataclass_fields__[node.target.id]
      paragraphs = inspect.cleandoc(doc.value.value).split("\n\n")
      text = "\n\n".join(" ".join(p.split()) for p in paragraphs).replace("``", "`")
      field.metadata = types.MappingProxyType({**field.metadata, "help": text})
  for hint in typing.get_type_hints(cls, include_extras=True).values():
    while typing.get_origin(hint) is typing.Annotated:
      hint = typing.get_args(hint)[0]
    if dataclasses.is_dataclass(hint) and isinstance(hint, type):
      flowing_help(hint)
  return cls


_BOX = "╭╮╰╯│─━┃"


def one_line(box: str) -> str:
  """The message of one of tyro's error boxes as one line: its text before the box's first rule,
  the wrapped lines joined (the title and the pointer to --help dropped)."""
  lines = box.strip().splitlines()
  if lines and lines[0].lstrip().startswith(("╭", "┏")):
    lines = lines[1:]  # the top border, with the title
  body: list[str] = []
  for raw in lines:
    text = raw.strip().strip("│┃").strip()
    if not text.strip(_BOX + " "):  # blank, or a rule: the message ends at the first rule
      if body and text:
        break
      continue
    body.append(text)
  return " ".join(body) or box.strip()


def cli(cls: type, **kwargs):
  """``tyro.cli(cls, **kwargs)`` with ``flowing_help``; a parsing error is one line on stderr,
  ``<prog>: error: <message>``, and exit code 2 (--help prints as tyro prints it)."""
  captured = io.StringIO()
  try:
    with contextlib.redirect_stderr(captured):
      return tyro.cli(flowing_help(cls), **kwargs)
  except SystemExit as e:
    if e.code not in (0, None):
      prog = kwargs.get("prog") or os.path.basename(sys.argv[0]) or "train.py"
      print(f"{prog}: error: {one_line(captured.getvalue())}", file=sys.stderr)
      raise SystemExit(2) from None
    raise
  finally:
    if not isinstance(sys.exc_info()[1], SystemExit) or sys.exc_info()[1].code in (0, None):
      sys.stderr.write(captured.getvalue())


# -- train.py's options -------------------------------------------------------------------------

DESCRIPTION = """Train SAC on a (constrained) CTC-MDP: the policy also picks each decision's physics timestep.

    python train.py --env ant --num-envs 256        # on a GPU: the fast recipe, constrained mode
    python train.py --env hopper --preset cpu       # about 5 minutes on a 2-core CPU
    python train.py --resume runs/hopper-...        # continue a run bit for bit

Ctrl-C or SIGTERM saves and exits (130 / 143); bad options exit 2 before anything compiles.
"""


@dataclasses.dataclass(frozen=True)
class Args:
  """Writes config.json, metrics.jsonl, TensorBoard scalars, checkpoints and curves.png."""

  env: str = "hopper"
  """hopper, walker2d or ant."""
  mode: Literal[MODES] = "constrained"
  """mdp (fixed δ), ctc (learned δ) or constrained (n·δ ≥ Δ)."""
  physics: str = "auto"
  """exact, fast or auto (envs/physics.py)."""
  backend: Literal[BACKENDS] = "jax"
  """MJX's jax, or warp (the [warp] extra)."""
  target_decision_dt: MaybeFloat = None
  """Mean decision time Δ (s), else Table 3."""
  decisions_per_episode: MaybeFloat = None
  """Decisions per episode, instead of Δ."""
  sim_dt_min: MaybeFloat = None
  """Smallest δ (s); None: Table 3."""
  sim_dt_max: MaybeFloat = None
  """Largest δ (s); None: Table 3."""
  episode_seconds: MaybeFloat = None
  """Episode duration H (s); None: Table 3."""
  time_map: tyro.conf.Suppress[Literal["log", "linear"]] = "log"
  """Time action -> δ: log (centred so the untrained policy takes decisions of Δ) or linear (the
  paper's affine map, whose midpoint is (δ_min + δ_max)/2); set by --recipe."""
  train: Annotated[tyro.conf.OmitArgPrefixes[TrainConfig], FLAT_GROUP] = dataclasses.field(default_factory=TrainConfig)
  run: Annotated[tyro.conf.OmitArgPrefixes[RunConfig], FLAT_GROUP] = dataclasses.field(default_factory=RunConfig)
  num_seeds: int = 1
  """Seeds trained together (vmapped)."""
  resume: MaybeStr = None
  """Continue the run in this directory."""
  compile_cache: MaybeStr = None
  """Compilation cache; None: ~/.cache/ctc-jax/jax; none: off."""
  preset: MaybeStr = None
  """Named scale: cpu."""
  recipe: MaybeStr = None
  """fast (GPU default), sac (CPU) or paper."""


# -- parsing ---------------------------------------------------------------------------------------

PRESETS: dict[str, dict[str, Any]] = {
    # About 5 minutes of Hopper on a 2-core CPU: small nets, a short budget, frequent evaluation.
    "cpu": {"run": dict(eval_every_env_steps=16_000), "train": dict(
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
    # A learner that uses the card: the best of the recipes measured in experiments/results/learning_gpu_*.json
    # (docs/benchmarks.md); 2M env steps: Ant at 5.9k env steps/s (one seed, one H100) ends in about 8 minutes.
    "fast": {"train": dict(num_envs=256, total_env_steps=2_000_000, iterations_per_chunk=100, batch_size=2048,
                           updates_per_step=64, critic_layer_norm=True)},
}
def default_recipe(preset: Optional[str], backend: str) -> str:
  """The recipe a run without ``--recipe`` uses: ``sac`` under a preset (its scale is the CPU's),
  else ``fast`` on a GPU and ``sac`` elsewhere."""
  return "fast" if preset is None and backend == "gpu" else "sac"


def _with_defaults(args: "Args", values: dict[str, Any]) -> "Args":
  """``args`` with the options of a preset or recipe (``values``; ``train`` and ``run`` for
  TrainConfig's and RunConfig's)."""
  return dataclasses.replace(args, **{k: v for k, v in values.items() if k not in ("train", "run")},
                             train=args.train.replace(**values.get("train", {})),
                             run=dataclasses.replace(args.run, **values.get("run", {})))


def named_defaults(argv: list[str]) -> "Args":
  """The defaults ``--preset`` and ``--recipe`` give: the preset's scale, then the recipe's method
  (``default_recipe`` where no ``--recipe`` is given)."""
  preset, recipe = _option(argv, "--preset"), _option(argv, "--recipe")
  args = Args()
  if preset is not None:
    if preset not in PRESETS:
      raise ValueError(f"unknown preset {preset!r}; known: {', '.join(PRESETS)}")
    args = dataclasses.replace(_with_defaults(args, PRESETS[preset]), preset=preset)
  if recipe is None:
    recipe = default_recipe(preset, jax.default_backend())
  if recipe not in RECIPES:
    raise ValueError(f"unknown recipe {recipe!r}; known: {', '.join(RECIPES)}")
  return dataclasses.replace(_with_defaults(args, RECIPES[recipe]), recipe=recipe)


def _args_from_json(tree: dict[str, Any]) -> Args:
  return Args(**{**json_fields(Args, tree), "train": TrainConfig.from_json(tree["train"]),
                 "run": RunConfig(**json_fields(RunConfig, tree["run"]))})


def parse_args(argv: list[str]) -> Args:
  """tyro over ``Args``; with ``--resume RUN_DIR`` the run's stored options are the defaults, with
  ``--preset NAME`` the preset's and with ``--recipe NAME`` the recipe's."""
  default = named_defaults(argv)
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
  return cli(Args, args=argv, default=default, description=DESCRIPTION, prog="train.py")


def main(argv: Optional[list[str]] = None) -> int:
  argv = sys.argv[1:] if argv is None else argv
  try:
    args = parse_args(argv)
    cache = run_setup.compile_cache_dir(args, jax.config.jax_compilation_cache_dir)
    if cache is not None:
      run_setup.check_cache_writable(cache)
    # before anything compiles: jax decides at its first compile whether a cache is used
    jax.config.update("jax_compilation_cache_dir", cache)
    setup = run_setup.prepare(args)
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



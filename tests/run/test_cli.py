"""train.py end to end in subprocesses (the README command, shrunk) and its option checks.

One tiny run per env (started together, since each compiles for a minute or two on CPU) writes
config.json, metrics.jsonl, TensorBoard scalars, a checkpoint and curves.png. The hopper run is
also the uninterrupted reference for a run stopped by SIGINT and resumed: the resumed run's
metrics must equal it bit-for-bit. The persistent compilation cache is passed on, so the
interrupted and resumed runs (same shapes as the reference) compile nothing.
"""

import dataclasses
import json
import math
import os
import pathlib
import signal
import subprocess
import sys
import time
import types
import typing

import numpy as np
import pytest
import tyro

from conftest import _CACHE, TINY_CLI_LEARNER, untimed
from ctc_jax.run.logger import read_metrics

ROOT = pathlib.Path(__file__).resolve().parents[2]
CHUNK = 4 * 25  # env steps per chunk of TINY
TINY = [*TINY_CLI_LEARNER, "--checkpoint-every", "1", "--keep-checkpoints", "2", "--no-progress",
        "--chunk-seconds", "0"]
REFERENCE_CHUNKS = 6


def _env(suite_cache: bool = True) -> dict:
  """The suite's compilation cache, or (``suite_cache=False``) none set: train.py's own option."""
  env = {**os.environ, "JAX_PLATFORMS": "cpu", "JAX_COMPILATION_CACHE_DIR": _CACHE,
         "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0.5",
         "JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES": "-1"}
  if not suite_cache:
    del env["JAX_COMPILATION_CACHE_DIR"]
  return env


def _start(*args: str, suite_cache: bool = True) -> subprocess.Popen:
  return subprocess.Popen([sys.executable, "train.py", *args], cwd=ROOT, env=_env(suite_cache),
                          stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _run(*args: str, timeout: float = 600) -> subprocess.CompletedProcess:
  return subprocess.run([sys.executable, "train.py", *args], cwd=ROOT, env=_env(),
                        capture_output=True, text=True, timeout=timeout)


def _lines(run_dir: pathlib.Path) -> list[dict]:
  return [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]


def _signal_after_first_chunk(run_dir: pathlib.Path, sig: int, *args: str) -> subprocess.CompletedProcess:
  """train.py ``args`` into ``run_dir``, sent ``sig`` once its first chunk is logged; its result."""
  proc = _start(*args, "--log-dir", str(run_dir.parent), "--run-name", run_dir.name)
  metrics = run_dir / "metrics.jsonl"
  deadline = time.monotonic() + 300
  while not (metrics.exists() and '"kind": "train"' in metrics.read_text()):
    assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()[1][-3000:]
    time.sleep(0.01)
  proc.send_signal(sig)
  out, err = proc.communicate(timeout=300)
  return subprocess.CompletedProcess(proc.args, proc.returncode, out, err)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
  """One finished tiny run per env: {env: (CompletedProcess-like, run_dir)}.

  Hopper evaluates every chunk; walker2d and ant skip evaluation (--eval-every-env-steps 0), which spares
  them a second compile of their env step. Walker2d, whose programs no other test compiles, runs
  with no cache in its environment and its own --compile-cache.
  """
  log_dir = tmp_path_factory.mktemp("runs")
  plans = {"hopper": ["--total-env-steps", str(REFERENCE_CHUNKS * CHUNK), "--eval-every-env-steps", str(CHUNK)],
           "walker2d": ["--total-env-steps", str(3 * CHUNK), "--eval-every-env-steps", "0",
                        "--compile-cache", str(log_dir / "walker2d_cache")],
           "ant": ["--total-env-steps", str(3 * CHUNK), "--eval-every-env-steps", "0"]}
  procs = {env: _start("--env", env, *TINY, *extra, "--log-dir", str(log_dir), "--run-name", env,
                       suite_cache=env != "walker2d")
           for env, extra in plans.items()}
  results = {}
  for env, proc in procs.items():
    out, err = proc.communicate(timeout=900)
    results[env] = (subprocess.CompletedProcess(proc.args, proc.returncode, out, err),
                    log_dir / env)
  return results


@pytest.mark.parametrize("env", ["hopper", "walker2d", "ant"])
def test_cli_run_writes_config_metrics_checkpoint_and_curves(runs, env):
  result, run_dir = runs[env]
  assert result.returncode == 0, result.stderr[-3000:]
  assert f"run dir: {run_dir}" in result.stdout.splitlines()
  assert "; exact physics, while_active line search on cpu)" in result.stdout  # what auto resolved to
  config = json.loads((run_dir / "config.json").read_text())
  assert config["env"] == env and config["env_config"]["mode"] == "constrained"
  assert config["train"]["num_envs"] == 4 and config["args"]["env"] == env
  records = _lines(run_dir)
  train = [r for r in records if r["kind"] == "train"]
  chunks = REFERENCE_CHUNKS if env == "hopper" else 3
  assert [r["env_steps"] for r in train] == [CHUNK * (i + 1) for i in range(chunks)]
  assert all(math.isfinite(r["critic_loss"]) and math.isfinite(r["lam"]) for r in train)
  assert train[-1]["grad_steps"] > 0  # learning started after 100 env steps
  assert records[-1]["event"] == "finished" and records[-1]["train_chunk_traces"] == 1
  assert sorted(int(p.name) for p in (run_dir / "checkpoints").iterdir() if p.name.isdigit()) \
      == [CHUNK * (chunks - 1), CHUNK * chunks]
  assert (run_dir / "curves.png").stat().st_size > 10_000
  assert any((run_dir / "tensorboard").iterdir())
  evals = [r for r in records if r["kind"] == "eval"]
  if env == "hopper":
    assert [r["env_steps"] for r in evals] == [CHUNK * i for i in range(chunks + 1)]
    assert all(r["eval_finished"] == 1.0 and r["eval_decisions"] > 0 for r in evals)
  else:
    assert evals == []
  if env == "walker2d":  # --compile-cache: the train chunk's program is stored there
    assert [p for p in (run_dir.parent / "walker2d_cache").iterdir() if p.name.startswith("jit_counted_chunk")]


def test_bench_learning_rows_are_one_per_seed_with_steps_seconds_return_and_decision_time(runs, tmp_path):
  """experiments/benchmarks/bench_learning.py's row of a run directory: the issue's fields, and the
  run's evaluations as [env_steps, seconds since the process start, return, mean decision time]."""
  import bench_learning
  _, run_dir = runs["hopper"]
  rows = bench_learning.rows_of(run_dir, "tiny", ["--num-envs", "4"])
  assert [(r["recipe"], r["env"], r["mode"], r["seed"], r["num_envs"], r["card"]) for r in rows] == [
      ("tiny", "hopper", "constrained", 0, 4, "cpu")]
  evals = read_metrics(run_dir)["eval"]
  assert [p[0] for p in rows[0]["evals"]] == [r["env_steps"] for r in evals] == [CHUNK * i for i in range(REFERENCE_CHUNKS + 1)]
  assert [p[2] for p in rows[0]["evals"]] == [r["eval_return"] for r in evals]
  seconds = [p[1] for p in rows[0]["evals"]]
  assert seconds == sorted(seconds) and seconds[0] > 0
  assert bench_learning.card_label("NVIDIA H100 80GB HBM3") == "gpu_h100"
  path = tmp_path / "learning_cpu.json"
  path.write_text(json.dumps({"rows": [{**rows[0], "recipe": "other"}]}))
  assert [r["recipe"] for r in bench_learning.merge(path, rows)] == ["other", "tiny"]  # other keys kept


def test_bench_learning_tables_the_return_at_1m_steps_and_by_each_minute():
  import bench_learning
  evals = [[0, 60, 10.0, 0.008], [500_000, 150, 20.0, 0.008], [1_003_520, 250, 30.0, 0.008],
           [1_500_000, 400, 40.0, 0.008]]
  assert bench_learning.at_steps(evals, 1_000_000) == 30.0  # the nearest evaluation, 0.35 % past
  assert bench_learning.at_steps(evals[:2], 1_000_000) is None  # none within 5 %
  assert [bench_learning.by_seconds(evals, s) for s in (180, 300, 600)] == [20.0, 30.0, None]
  rows = [{"env": "hopper", "recipe": "fast", "mode": "mdp", "card": "gpu_h100", "seed": s,
           "evals": [[1_000_000, 170, r, 0.008], [2_000_000, 290, r + 100, 0.008]]} for s, r in ((0, 1000.0), (1, 2000.0))]
  assert bench_learning.table(rows).splitlines()[2] == (
      "| hopper | fast | mdp | gpu_h100 | 2 | 1500 ± 707 | 1500 ± 707 | 1600 ± 707 | — |")


def test_policy_transfer_checks_the_policy_of_a_run_directory(runs, tmp_path):
  """experiments/paper/policy_transfer.py --run-dir: the run's deployed policy in Gymnasium, with
  the env, mode, physics and card read from the run; a run with no policy yet is refused."""
  import policy_transfer
  _, run_dir = runs["hopper"]
  out = policy_transfer.main(policy_transfer.Args(run_dir=run_dir, simulators=("gymnasium",), episodes=2))
  assert (out["env"], out["mode"], out["tag"]) == ("hopper", "constrained", run_dir.name)
  assert (out["trained_with"], out["trained_on"]) == ("exact", "cpu:cpu")
  gym = out["simulators"]["gymnasium"]
  assert np.shape(gym["eval_return"]) == (1, 2) and np.all(np.isfinite(gym["eval_return"]))
  target = json.loads((run_dir / "config.json").read_text())["env_config"]["target_decision_dt"]
  assert min(gym["eval_decision_dt"][0]) >= 0.999 * target  # the deployed action's budget guard
  assert json.loads((run_dir / "policy_transfer.json").read_text())["simulators"].keys() == {"gymnasium"}
  (tmp_path / "config.json").write_text((run_dir / "config.json").read_text())
  with pytest.raises(SystemExit, match="has no policy.msgpack yet"):
    policy_transfer.main(policy_transfer.Args(run_dir=tmp_path, simulators=("gymnasium",)))


def test_compile_cache_is_the_option_else_jax_setting_else_the_default(cli):
  args = cli.parse_args([])
  assert cli.compile_cache_dir(args, None) == os.path.expanduser("~/.cache/ctc-jax/jax")
  assert cli.compile_cache_dir(args, "/jax/own") == "/jax/own"
  given = cli.parse_args(["--compile-cache", "/given"])
  assert cli.compile_cache_dir(given, "/jax/own") == "/given"
  assert cli.compile_cache_dir(cli.parse_args(["--compile-cache", "none"]), "/jax/own") is None


@pytest.mark.parametrize("argv,message", [
    (["--env", "nope"], "unknown environment 'nope'"),
    (["--sim-dt-min", "0.01", "--sim-dt-max", "0.001"], "timestep bounds are reversed"),
    (["--num-envs", "64", "--env-chunk", "24"], "env_chunk=24 does not divide num_envs=64"),
], ids=["unknown-env", "reversed-dt-bounds", "env-chunk-not-dividing"])
def test_bad_input_exits_2_with_one_line_before_compiling(argv, message, tmp_path):
  start = time.perf_counter()
  result = _run(*argv, "--log-dir", str(tmp_path), timeout=120)
  assert result.returncode == 2, result.stderr[-2000:]
  errors = [line for line in result.stderr.splitlines() if line.startswith("train.py: error:")]
  assert len(errors) == 1 and message in errors[0], result.stderr[-2000:]
  assert "Traceback" not in result.stderr
  assert list(tmp_path.iterdir()) == []  # no run directory
  assert time.perf_counter() - start < 60  # refused before anything compiles (a compile is minutes)


@pytest.fixture(scope="module")
def cli():
  """train.py's command line in-process: ctc_jax.cli (its main returns the exit code) with
  ctc_jax.run.setup's prepare."""
  from ctc_jax import cli as train_cli
  from ctc_jax.run import setup
  return types.SimpleNamespace(**{name: getattr(train_cli, name) for name in ("Args", "TrainConfig", "main",
                                                                            "parse_args")},
                               prepare=setup.prepare, compile_cache_dir=setup.compile_cache_dir)


def test_help_flows_each_docstring_as_one_paragraph(cli, capsys, monkeypatch):
  """Each option's help is its docstring as flowing text: at a width that holds 160 characters
  per line, the start of every docstring appears on one line (tyro on its own kept the source's
  line breaks, so the help column came out ragged)."""
  monkeypatch.setenv("COLUMNS", "400")
  with pytest.raises(SystemExit):
    cli.parse_args(["--help"])
  out = capsys.readouterr().out
  checked = 0
  from ctc_jax.sac.parts import PARTS
  from ctc_jax.run.config import RunConfig
  for cls in (cli.Args, cli.TrainConfig, RunConfig, *PARTS.values()):
    hints = typing.get_type_hints(cls, include_extras=True)
    for field in dataclasses.fields(cls):
      help_text = field.metadata.get("help")
      if help_text is None or "Suppress" in str(hints[field.name]):  # set by --recipe, not an option
        continue
      start = " ".join(help_text[:160].split()[:-1])
      assert start in out, (field.name, start)
      checked += 1
  assert checked > 50


def test_the_command_line_keeps_xlas_cpp_logs_out_unless_asked():
  """XLA logs a long compile as an error ("Very slow compile?"): the CLI sets TF_CPP_MIN_LOG_LEVEL
  before jax is imported (``import ctc_jax`` imports no jax), unless the user set it."""
  probe = ("import sys, os, ctc_jax; assert 'jax' not in sys.modules; import ctc_jax.cli; "
           "print(os.environ['TF_CPP_MIN_LOG_LEVEL'])")
  env = {k: v for k, v in os.environ.items() if k != "TF_CPP_MIN_LOG_LEVEL"}
  for given, expected in ((None, "3"), ("0", "0")):
    out = subprocess.run([sys.executable, "-c", probe], env=env if given is None else {**env, "TF_CPP_MIN_LOG_LEVEL": given},
                         capture_output=True, text=True, check=True).stdout
    assert out.split() == [expected]


def test_help_is_under_120_lines_and_says_what_the_options_do_today(cli, capsys, monkeypatch):
  monkeypatch.setenv("COLUMNS", "80")
  with pytest.raises(SystemExit):
    cli.parse_args(["--help"])
  out = capsys.readouterr().out
  assert len(out.splitlines()) < 120
  for word in ("earlier", "before 20", "as before", "used to", "no longer", "since 20", "legacy"):
    assert word not in out.lower(), word


@dataclasses.dataclass(frozen=True)
class _Inner:
  depth: int = 1
  """How deep: one
  line, then ``two``.

  A second paragraph."""


@dataclasses.dataclass(frozen=True)
class _Outer:
  inner: tyro.conf.OmitArgPrefixes[_Inner] = dataclasses.field(default_factory=_Inner)
  width: float = 2.0
  """Wide
  enough."""
  bare: int = 0


def test_flowing_help_joins_lines_keeps_paragraphs_and_reaches_nested_dataclasses():
  from ctc_jax.cli import flowing_help
  assert flowing_help(_Outer) is _Outer
  helps = {f.name: f.metadata.get("help") for c in (_Outer, _Inner) for f in dataclasses.fields(c)}
  assert helps == {"inner": None, "width": "Wide enough.", "bare": None,
                   "depth": "How deep: one line, then `two`.\n\nA second paragraph."}


@pytest.mark.parametrize("argv,message", [
    (["--target-decision-dt", "0.01", "--decisions-per-episode", "800"], "not both"),
    (["--decisions-per-episode", "100"], "target_decision_dt=0.08 s cannot be reached"),
    (["--num-envs", "6", "--batch-size", "0"], "batch_size must be >= 1"),
    (["--total-env-steps", "10"], "less than one iteration"),
    (["--total-env-steps", "1000"], "learning_starts=10000 is not below the budget of 960 env steps"),
    (["--actor-lr", "nan"], "actor_lr must be a finite number >= 0"),
    (["--dual-window", "0"], "dual_window must be >= 1"),
    (["--target-decision-dt", "0.025"], "= 0.027 s, longer than the longest decision"),
    (["--eval-every-env-steps", "-1"], "eval_every_env_steps must be >= 0"),
    (["--env", "ant", "--physics", "nope"], "unknown physics profile 'nope'"),
    (["--chunk-seconds", "-1"], "chunk_seconds must be a finite number >= 0"),
    (["--dual-margin", "-0.1"], "dual_margin must be a finite number >= 0"),
    (["--compile-cache", "/proc/no-cache-here"], "compile_cache: cannot create /proc/no-cache-here"),
    (["--mode", "mdp", "--target-decision-dt-range", "0.006", "0.012"], "needs λ: the constrained mode"),
    (["--target-decision-dt-range", "0.006", "0.03"], "must lie within"),
], ids=["dt-and-budget", "unreachable-budget", "zero-batch", "budget-below-an-iteration",
        "no-gradient-step", "nan-learning-rate", "zero-dual-window", "target-beyond-margin",
        "zero-eval-interval", "unknown-physics", "negative-chunk-seconds", "negative-margin",
        "unwritable-compile-cache", "context-without-lambda", "context-beyond-decisions"])
def test_bad_option_is_refused_with_exit_code_2(cli, argv, message, tmp_path, capsys):
  assert cli.main([*argv, "--log-dir", str(tmp_path)]) == 2
  err = capsys.readouterr().err
  assert err.startswith("train.py: error:") and message in err and err.count("\n") == 1, err
  assert list(tmp_path.iterdir()) == []


def test_on_resume_a_given_target_replaces_the_stored_decision_budget(cli, tmp_path):
  (tmp_path / "config.json").write_text(json.dumps({"args": {"env": "walker2d", "decisions_per_episode": 500,
                                                             "train": {}, "run": {}}}))
  args = cli.parse_args(["--resume", str(tmp_path), "--target-decision-dt", "0.01"])
  assert (args.target_decision_dt, args.decisions_per_episode) == (0.01, None)
  args = cli.parse_args(["--resume", str(tmp_path)])
  assert (args.target_decision_dt, args.decisions_per_episode) == (None, 500)


def test_decisions_per_episode_sets_the_target_decision_time(cli):
  args = cli.parse_args(["--env", "walker2d", "--decisions-per-episode", "500",
                         "--episode-seconds", "4"])
  assert cli.prepare(args).env.config.target_decision_dt == pytest.approx(4.0 / 500)


def test_physics_auto_runs_exact_on_a_cpu_and_the_table_on_an_accelerator(cli):
  from envs import physics
  setup = cli.prepare(cli.parse_args(["--env", "hopper"]))
  assert (setup.args.physics, setup.env.config.physics) == ("exact", "exact")  # config.json: exact
  assert cli.prepare(cli.parse_args(["--env", "hopper", "--physics", "fast"])).env.config.physics == "fast"
  assert set(physics.AUTO_ON_ACCELERATOR) == set(physics.PROFILES)
  for env, profile in physics.AUTO_ON_ACCELERATOR.items():
    assert physics.resolve(env, "auto", "gpu") == physics.resolve(env, "auto", "tpu") == profile
    assert physics.resolve(env, "auto", "cpu") == "exact"
    assert physics.get(env, profile).name == profile
  assert physics.resolve("ant", "fast", "cpu") == "fast" and physics.resolve("ant", "exact", "gpu") == "exact"


def test_the_line_search_run_is_recorded_and_a_resume_may_change_it_or_the_env_chunk(cli):
  """config.json records the loop run (the CPU's), and a checkpoint written with another loop or
  env chunk (the same run to float32 round-off) resumes; the physics' products are float32."""
  from ctc_jax.run import checkpoint
  auto = cli.prepare(cli.parse_args(["--env", "hopper"]))
  assert auto.env.config.linesearch == "while_active"  # auto on a CPU
  stored = checkpoint.resolved_config(auto.config, auto.env)
  other = {**stored, "env_config": {**stored["env_config"], "linesearch": "closed_form"}}
  assert checkpoint.incompatibilities(other, stored) == []
  chunked = cli.prepare(cli.parse_args(["--env", "hopper", "--env-chunk", "16"]))
  assert checkpoint.incompatibilities(stored, checkpoint.resolved_config(chunked.config, chunked.env)) == []
  assert "matmul_precision" not in stored["env_config"]


def test_the_paper_recipe_sets_its_method_and_options_beside_it_override_it(cli):
  paper = cli.parse_args(["--recipe", "paper", "--env", "hopper"])
  assert (paper.recipe, paper.time_map, paper.train.dual.dual_estimator, paper.train.guard.train_budget_guard) == (
      "paper", "linear", "policy", "off")
  ours = cli.parse_args([])
  assert (ours.recipe, ours.time_map, ours.train.dual.dual_estimator, ours.train.guard.train_budget_guard) == (
      "sac", "log", "collected", "chunk_pooled")
  both = cli.parse_args(["--preset", "cpu", "--recipe", "paper", "--num-envs", "16"])
  assert (both.train.num_envs, both.train.total_env_steps, both.time_map) == (16, 96_000, "linear")
  setup = cli.prepare(paper)
  assert setup.env.config.time_map == "linear"
  assert cli.main(["--recipe", "fastest"]) == 2


def test_the_gpu_runs_the_fast_recipe_by_default_and_the_cpu_preset_keeps_sac(cli, monkeypatch):
  from ctc_jax import cli as train_cli
  assert [train_cli.default_recipe(p, b) for p, b in ((None, "gpu"), (None, "cpu"), ("cpu", "gpu"))] == [
      "fast", "sac", "sac"]
  monkeypatch.setattr(train_cli.jax, "default_backend", lambda: "gpu")
  mission = cli.parse_args(["--env", "ant", "--num-envs", "256"])  # the mission's command
  fast = train_cli.RECIPES["fast"]["train"]
  assert mission.recipe == "fast" and mission.train.num_envs == 256
  assert {k: mission.train.flat()[k] for k in fast if k != "num_envs"} == {
      k: v for k, v in fast.items() if k != "num_envs"}
  assert cli.parse_args([]).train.num_envs == fast["num_envs"]
  assert cli.parse_args(["--recipe", "sac"]).train.sac.critic_bins == 0
  preset = cli.parse_args(["--preset", "cpu"])
  assert (preset.recipe, preset.train.sac.updates_per_step, preset.train.sac.critic_layer_norm) == ("sac", 8, False)


def test_config_json_records_the_env_chunk_the_env_step_runs(cli):
  """derived.env_chunk is the chunk of the env named (Ant's auto chunk is smaller), or the user's."""
  from ctc_jax.run import runner
  chunks = {argv: runner.resolved(cli.prepare(cli.parse_args(list(argv))))["derived"]["env_chunk"]
            for argv in (("--env", "ant", "--num-envs", "256"), ("--env", "hopper", "--num-envs", "256"),
                         ("--env", "ant", "--num-envs", "256", "--env-chunk", "0"),
                         ("--env", "ant", "--num-envs", "16"))}
  assert list(chunks.values()) == [8, 16, 0, 0], chunks


def test_preset_cpu_sets_the_small_scale_and_explicit_options_override_it(cli):
  args = cli.parse_args(["--env", "hopper", "--preset", "cpu"])
  assert (args.train.num_envs, args.train.total_env_steps, args.train.sac.actor_hidden,
          args.run.eval_every_env_steps) == (32, 96_000, (128, 128), 16_000)
  args = cli.parse_args(["--preset", "cpu", "--num-envs", "16", "--eval-every-env-steps", "3000"])
  assert (args.train.num_envs, args.train.total_env_steps, args.run.eval_every_env_steps) == (16, 96_000, 3000)
  assert cli.main(["--preset", "gpu"]) == 2


@pytest.fixture(scope="module")
def interrupted(runs, tmp_path_factory):
  """The hopper reference config with a huge budget, sent SIGINT once its first chunk is logged
  (no evaluation: it never touches the train state, and skipping it saves a trace)."""
  assert runs["hopper"][0].returncode == 0  # its compiled train chunk is in the cache now
  run_dir = tmp_path_factory.mktemp("interrupted") / "hopper"
  return _signal_after_first_chunk(run_dir, signal.SIGINT, "--env", "hopper", *TINY, "--total-env-steps",
                                   str(10**7), "--eval-every-env-steps", "0"), run_dir


def test_sigint_saves_the_last_chunk_and_exits_130(interrupted):
  result, run_dir = interrupted
  assert result.returncode == 130, result.stderr[-3000:]
  assert "Traceback" not in result.stderr
  assert f"resume with: python train.py --resume {run_dir}" in result.stdout
  records = _lines(run_dir)
  last_train = [r for r in records if r["kind"] == "train"][-1]
  assert records[-1]["event"] == "interrupted"
  assert records[-1]["checkpoint_step"] == last_train["env_steps"] < REFERENCE_CHUNKS * CHUNK
  assert str(last_train["env_steps"]) in os.listdir(run_dir / "checkpoints")
  assert (run_dir / "curves.png").exists()


def test_resume_continues_bit_for_bit_from_the_saved_step(runs, interrupted):
  _, run_dir = interrupted
  saved = _lines(run_dir)[-1]["checkpoint_step"]
  result = _run("--resume", str(run_dir), "--total-env-steps", str(REFERENCE_CHUNKS * CHUNK))
  assert result.returncode == 0, result.stderr[-3000:]
  assert f"resuming from env step {saved}" in result.stdout
  records = _lines(run_dir)
  resume_at = next(i for i, r in enumerate(records) if r.get("event") == "resume")
  assert records[resume_at]["env_steps"] == saved
  assert records[resume_at + 1]["event"] == "compiled" and records[resume_at + 1]["compile_seconds"] > 0
  assert records[resume_at + 2]["kind"] == "train" and records[resume_at + 2]["env_steps"] == saved + CHUNK
  assert records[-1]["event"] == "finished" and records[-1]["train_chunk_traces"] == 1
  # Interrupted + resumed = uninterrupted, in every logged number of every chunk.
  reference, resumed = read_metrics(runs["hopper"][1]), read_metrics(run_dir)
  assert len(resumed["train"]) == REFERENCE_CHUNKS
  assert untimed(resumed["train"]) == untimed(reference["train"])


def test_paced_calls_log_the_same_chunks_as_one_call_per_chunk(runs, tmp_path):
  """--chunk-seconds splits chunks and evaluations into calls sized by wall-clock; the logged
  chunks are the unpaced reference's exactly, and its evaluations up to float rounding."""
  result = _run("--env", "hopper", *TINY, "--total-env-steps", str(REFERENCE_CHUNKS * CHUNK),
                "--eval-every-env-steps", str(CHUNK), "--chunk-seconds", "0.001", "--log-dir", str(tmp_path),
                "--run-name", "paced")
  assert result.returncode == 0, result.stderr[-3000:]
  paced, reference = read_metrics(tmp_path / "paced"), read_metrics(runs["hopper"][1])
  assert max(r["chunk_calls"] for r in paced["train"]) > 1
  assert untimed(paced["train"]) == untimed(reference["train"])
  for kind in ("train", "eval"):
    assert [r["env_steps"] for r in paced[kind]] == [r["env_steps"] for r in reference[kind]]
    for got, want in zip(untimed(paced[kind]), untimed(reference[kind])):
      for name, value in want.items():
        if isinstance(value, float):
          np.testing.assert_allclose(got[name], value, rtol=1e-4, atol=1e-6, err_msg=name)
        else:
          assert got[name] == value, name


def test_sigint_inside_a_long_chunk_stops_within_seconds_and_resumes(runs, tmp_path):
  """A chunk of 10^5 iterations run in calls of about 0.3 s: Ctrl-C is answered at the end of the
  call in flight, the part of the chunk done is logged and checkpointed, and --resume finishes it."""
  args = ["--env", "hopper", *TINY, "--iterations-per-chunk", "100000", "--total-env-steps",
          str(4 * 100_000), "--eval-every-env-steps", "0", "--chunk-seconds", "0.3"]
  proc = _start(*args, "--log-dir", str(tmp_path), "--run-name", "long")
  deadline = time.monotonic() + 300
  line = ""
  while not line.startswith("compiled in"):
    assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()[1][-3000:]
    line = proc.stdout.readline()
  time.sleep(3.0)
  proc.send_signal(signal.SIGINT)
  sent = time.monotonic()
  out, err = proc.communicate(timeout=120)
  assert proc.returncode == 130, err[-3000:]
  assert time.monotonic() - sent < 15.0
  records = _lines(tmp_path / "long")
  train = [r for r in records if r["kind"] == "train"]
  assert len(train) == 1 and 0 < train[0]["env_steps"] < 4 * 100_000
  assert records[-1]["event"] == "interrupted" and records[-1]["checkpoint_step"] == train[0]["env_steps"]
  # Resume with chunks that end 2 iterations after the saved step (chunking may change on resume).
  saved = train[0]["env_steps"]
  end = saved // 4 + 2
  result = _run("--resume", str(tmp_path / "long"), "--iterations-per-chunk", str(end),
                "--total-env-steps", str(4 * end), timeout=300)
  assert result.returncode == 0, result.stderr[-3000:]
  records = _lines(tmp_path / "long")
  assert [r["env_steps"] for r in records if r["kind"] == "train"] == [saved, 4 * end]
  assert records[-1]["event"] == "finished" and records[-1]["checkpoint_step"] == 4 * end


def test_a_run_interrupted_mid_chunk_and_resumed_logs_the_uninterrupted_chunks(runs, tmp_path):
  """SIGINT between paced calls of a chunk: the part done is logged and saved; resumed in calls
  split another way, every chunk's record is the uninterrupted run's, exactly."""
  cut = _signal_after_first_chunk(tmp_path / "cut", signal.SIGINT, "--env", "hopper", *TINY, "--total-env-steps",
                                  str(10**7), "--eval-every-env-steps", "0", "--chunk-seconds", "0.001")
  assert cut.returncode == 130, cut.stderr[-3000:]
  result = _run("--resume", str(tmp_path / "cut"), "--total-env-steps", str(REFERENCE_CHUNKS * CHUNK))
  assert result.returncode == 0, result.stderr[-3000:]
  reference, resumed = read_metrics(runs["hopper"][1])["train"], read_metrics(tmp_path / "cut")["train"]
  chunk_ends = {r["env_steps"] for r in reference}
  assert untimed([r for r in resumed if r["env_steps"] in chunk_ends]) == untimed(reference)
  assert all(r["env_steps"] % CHUNK for r in resumed if r["env_steps"] not in chunk_ends)  # a cut chunk's part


def test_resume_with_an_incompatible_option_is_refused_naming_it(interrupted):
  _, run_dir = interrupted
  before = (run_dir / "metrics.jsonl").read_text()
  result = _run("--resume", str(run_dir), "--batch-size", "8", "--actor-hidden", "32", "32",
                timeout=120)
  assert result.returncode == 2, result.stderr[-2000:]
  assert "train.sac.batch_size: 16 -> 8" in result.stderr
  assert "train.sac.actor_hidden: [16, 16] -> [32, 32]" in result.stderr
  assert (run_dir / "metrics.jsonl").read_text() == before


def test_help_documents_the_options():
  result = _run("--help", timeout=60)
  assert result.returncode == 0
  for flag in ("--mode", "--seed", "--total-env-steps", "--target-decision-dt",
               "--decisions-per-episode", "--sim-dt-min", "--sim-dt-max", "--actor-lr",
               "--batch-size", "--updates-per-step", "--buffer-size", "--eval-every-env-steps", "--recipe",
               "--log-dir", "--checkpoint-every", "--resume", "--compile-cache"):
    assert flag in result.stdout, flag

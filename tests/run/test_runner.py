"""The host runner on the probe env: several seeds in one vmapped run, the wall-clock budget."""

from __future__ import annotations

import dataclasses
import pathlib
import re
import time

import flax.serialization
import jax
import numpy as np
import pytest

from conftest import WALL_CLOCK, untimed
from ctc_jax import TrainConfig
from ctc_jax.evaluate import make_evaluation_steps
from ctc_jax.run.config import RunConfig
from ctc_jax.run.logger import read_metrics
from ctc_jax.run.runner import POLICY_FILE, Setup, run
from ctc_jax.sac.train import make_train
from envs.probe import TrackingProbe
from ctc_jax.cli import Args

TINY = TrainConfig.of(num_envs=4, total_env_steps=4 * 20 * 3, iterations_per_chunk=20, batch_size=16,
                      updates_per_step=2, buffer_size=400, learning_starts=40, actor_hidden=(16, 16),
                      critic_hidden=(16, 16), eval_envs=4)


def _setup(run_dir, config=TINY, num_seeds=1, max_minutes=None, eval_every_iterations=TINY.iterations_per_chunk) -> Setup:
  env = TrackingProbe("constrained")
  init, train_chunk, _ = make_train(config, env)
  run_config = RunConfig(progress=False, chunk_seconds=0.0, max_minutes=max_minutes)
  return Setup(args=Args(train=config, run=run_config), env=env, config=config,
               run_dir=run_dir, resuming=False, steps_per_chunk=config.num_envs * config.iterations_per_chunk,
               eval_every_iterations=eval_every_iterations,
               make_fns=(init, train_chunk, make_evaluation_steps(config, env)),
               num_seeds=num_seeds)


_COMPARED = ("episode_return", "decision_dt", "lam", "alpha", "critic_loss", "eval_return", "eval_decision_dt")


@pytest.fixture(scope="module")
def two_seeds(tmp_path_factory):
  base = tmp_path_factory.mktemp("runner")
  assert run(_setup(base / "both", num_seeds=2)) == 0
  assert run(_setup(base / "second", TINY.replace(seed=1))) == 0
  return base


def test_each_seed_of_a_vmapped_run_is_logged_and_matches_its_own_run(two_seeds):
  both, second = read_metrics(two_seeds / "both"), read_metrics(two_seeds / "second")
  for kind in ("train", "eval"):
    assert sorted({r["seed"] for r in both[kind]}) == [0, 1]
    assert len(both[kind]) == 2 * len(second[kind]) == 2 * (3 + (kind == "eval"))
    mine = [r for r in both[kind] if r["seed"] == 1]
    for a, b in zip(mine, second[kind]):
      assert a["env_steps"] == b["env_steps"]
      for name in _COMPARED:
        if name in b and b[name] is not None:
          assert a[name] == pytest.approx(b[name], rel=1e-3, abs=1e-5), (kind, a["env_steps"], name)
  seed0 = [r["episode_return"] for r in both["train"] if r["seed"] == 0]
  assert seed0 != [r["episode_return"] for r in both["train"] if r["seed"] == 1]  # different seeds
  # the deployed policy of both seeds, stacked, is saved beside the metrics
  raw = flax.serialization.msgpack_restore((two_seeds / "both" / POLICY_FILE).read_bytes())
  leaves = jax.tree_util.tree_leaves(raw["actor_params"])
  assert leaves and all(np.shape(x)[0] == 2 for x in leaves)


def test_a_run_directory_loads_with_its_config_and_a_seed_axis_and_acts(two_seeds):
  """ctc_jax.saved.load: the policy of a one-seed run gets a seed axis of length 1, a vmapped
  run's keeps its own; the TrainConfig is the run's; each seed's deployed action is its own."""
  from ctc_jax import saved
  from envs.state import EpisodeStats
  env = TrackingProbe("constrained")
  obs, episode = np.linspace(-1.0, 1.0, env.observation_size, dtype=np.float32), EpisodeStats.zeros()
  actions = {}
  for name, seeds, seed in (("both", 2, 0), ("second", 1, 1)):
    run = saved.load(two_seeds / name, env=env)
    assert run.config == TINY.replace(seed=seed) and run.num_seeds == seeds
    assert {np.shape(x)[0] for x in jax.tree_util.tree_leaves(run.policy)} == {seeds}
    actions[name] = [np.asarray(jax.jit(run.act, static_argnums=2)(obs, episode, i)) for i in range(seeds)]
  assert actions["both"][0].shape == (env.action_size,) and np.all(np.abs(actions["both"][0]) <= 1)
  assert not np.allclose(actions["both"][0], actions["both"][1])  # two seeds, two policies
  np.testing.assert_allclose(actions["both"][1], actions["second"][0], rtol=1e-3, atol=1e-5)  # seed 1 alone
  with pytest.raises(ValueError, match="seed index 2 out of range: the run has 2 seed"):
    run = saved.load(two_seeds / "both", env=env).seed_policy(2)
  with pytest.raises(ValueError, match="is not a train.py run directory"):
    saved.load(two_seeds, env=env)


def test_evaluations_fall_at_their_own_cadence_whatever_the_chunk_length(tmp_path, capsys):
  """Every 15 iterations with chunks of 20: the calls stop at each evaluation point, the chunks
  are logged where they end, and the records are those of one call per chunk."""
  assert run(_setup(tmp_path / "every15", eval_every_iterations=15)) == 0
  metrics = read_metrics(tmp_path / "every15", kinds=("train", "eval"))
  assert [r["env_steps"] for r in metrics["eval"]] == [0, 60, 120, 180, 240]
  assert [r["env_steps"] for r in metrics["train"]] == [80, 160, 240]
  # calls stop at the first gradient step (iteration 9) and at each evaluation: 9 + 6 + 5, 10 + 10, 5 + 15
  assert [r["chunk_calls"] for r in metrics["train"]] == [3, 2, 2]
  assert run(_setup(tmp_path / "every20")) == 0
  assert untimed(metrics["train"]) == untimed(read_metrics(tmp_path / "every20", kinds=("train",))["train"])
  assert "budget Δ = 0.1 s (mean decision time ≥ 0.97·Δ after the first quarter): " in capsys.readouterr().out


def test_the_budget_verdict_counts_the_chunks_after_the_first_quarter_below_0_97_delta():
  from ctc_jax.run.report import budget_verdict
  chunks = [(100, 0.05), (200, 0.0990), (300, 0.0960), (400, 0.1020)]  # the first is in the first quarter
  assert budget_verdict(chunks, 0.1, 400).endswith("missed by 1 of 3 chunks, lowest 0.960·Δ")
  assert budget_verdict(chunks[:2] + chunks[3:], 0.1, 400).endswith("held by every chunk, lowest 0.990·Δ")
  assert "no chunk after the first quarter" in budget_verdict(chunks[:1], 0.1, 400)


def test_the_default_cadence_is_a_tenth_of_the_budget():
  from ctc_jax import cli
  from ctc_jax.run import setup as run_setup
  setup = run_setup.prepare(cli.parse_args(["--env", "hopper", "--total-env-steps", "200000", "--num-envs", "64",
                                          "--log-dir", "/tmp/ctc-never-made"]))
  assert setup.eval_every_iterations == 200_000 // 64 // 10
  assert not pathlib.Path("/tmp/ctc-never-made").exists()


def test_a_budget_of_part_of_a_chunk_runs_to_the_budget(tmp_path):
  """2 chunks of 20 iterations and 7 more: the last chunk runs the 7, is logged, evaluated, saved."""
  config = TINY.replace(total_env_steps=4 * (2 * 20 + 7) + 3)  # the 3 is not a whole iteration
  assert (config.num_chunks, config.iterations) == (3, 47)
  assert run(_setup(tmp_path / "evaluated", config)) == 0
  metrics = read_metrics(tmp_path / "evaluated", kinds=("train", "eval", "event"))
  assert [r["env_steps"] for r in metrics["train"]] == [80, 160, 188]
  assert [r["env_steps"] for r in metrics["eval"]] == [0, 80, 160, 188]
  assert metrics["event"][-1]["event"] == "finished" and metrics["event"][-1]["checkpoint_step"] == 188
  assert metrics["event"][-1]["policy_env_steps"] == 188  # the last evaluation's, of the final state
  # without evaluations the deployed policy is still written, once, at the end
  assert run(_setup(tmp_path / "unevaluated", config, eval_every_iterations=0)) == 0
  assert read_metrics(tmp_path / "unevaluated", kinds=("eval",))["eval"] == []
  assert (tmp_path / "unevaluated" / POLICY_FILE).exists()
  assert read_metrics(tmp_path / "unevaluated", kinds=("event",))["event"][-1]["policy_env_steps"] == 188


def test_a_wall_budget_stops_after_the_chunk_that_crosses_it_evaluated_and_saved(tmp_path):
  assert run(_setup(tmp_path, max_minutes=1e-8)) == 0
  metrics = read_metrics(tmp_path, kinds=("train", "eval", "event"))
  assert [r["env_steps"] for r in metrics["train"]] == [80]
  assert [r["env_steps"] for r in metrics["eval"]] == [0, 80]  # untrained, then the last chunk
  assert metrics["event"][-1]["event"] == "time budget reached"
  assert metrics["event"][-1]["checkpoint_step"] == 80
  assert (tmp_path / POLICY_FILE).exists()


def test_the_bar_rate_starts_with_training_not_with_the_first_evaluation(tmp_path, monkeypatch):
  """The start of the untrained policy's evaluation comes before any training step. Ant's took 75 s
  on the 2-core CPU and, counted in the bar's first rate, showed 12.6 steps/s and an ETA of 22 h
  while the first chunks ran at about 170 decisions/s."""
  from ctc_jax.run import runner as runner_module
  pause, rates, evaluate = 1.0, [], runner_module.Runner.start_eval

  def slow_first_eval(self, state, env_steps, *a):
    evaluate(self, state, env_steps, *a)
    if env_steps == 0:
      time.sleep(pause)

  class Bar(runner_module.tqdm):
    def __init__(self, *args, **kwargs):
      super().__init__(*args, **kwargs, mininterval=0)  # a rate at every update, however fast

    def update(self, n=1):
      super().update(n)
      rates.append(self.format_dict["rate"])

  monkeypatch.setattr(runner_module.Runner, "start_eval", slow_first_eval)
  monkeypatch.setattr(runner_module, "tqdm", Bar)
  setup = _setup(tmp_path)
  setup.args = dataclasses.replace(setup.args, run=dataclasses.replace(setup.run, progress=True))
  assert run(setup) == 0
  first = next(r for r in rates if r is not None)
  assert first > 2 * TINY.num_envs * TINY.iterations_per_chunk / pause  # one chunk's steps over far less than the pause


class _TwoPerCall:
  """A Pacer whose calls run 2 units (iterations, or evaluation decisions) each, whatever they take."""

  def __init__(self, target_seconds, max_units, first=4, growth=4.0):
    pass

  def size(self, remaining):
    return min(2, remaining)

  def observe(self, units, seconds):
    pass

  def restart(self):
    pass


def _first_updates_see(run_dir, monkeypatch):
  """Runs TINY in calls of 2 iterations and evaluation segments of 2 decisions (the probe's
  evaluation takes 21 of them); returns, per bar update, whether an evaluation was logged by then,
  and the postfixes shown."""
  from tqdm import tqdm  # not runner_module.tqdm, which an earlier call may have patched
  from ctc_jax.run import runner as runner_module
  seen, postfixes = [], []

  class Bar(tqdm):
    def update(self, n=1):
      super().update(n)
      seen.append('"kind": "eval"' in (run_dir / "metrics.jsonl").read_text())

    def set_postfix_str(self, s="", refresh=True):
      postfixes.append(s)
      super().set_postfix_str(s, refresh)

  monkeypatch.setattr(runner_module, "Pacer", _TwoPerCall)
  monkeypatch.setattr(runner_module, "tqdm", Bar)
  setup = _setup(run_dir)
  setup.args = dataclasses.replace(setup.args, run=dataclasses.replace(setup.run, progress=True))
  assert run(setup) == 0
  return seen, postfixes


def test_training_shows_progress_while_the_first_evaluation_runs_and_logs_the_same(tmp_path, monkeypatch):
  """In calls of 2 iterations and 2 decisions, the first training call comes before the untrained
  policy's evaluation has ended, and the run logs what one call per chunk and per evaluation logs.
  From the first training call on, the bar shows that call's own rate (the bar's counts evaluations)."""
  interleaved, postfixes = _first_updates_see(tmp_path / "interleaved", monkeypatch)
  assert run(_setup(tmp_path / "blocking")) == 0  # chunk_seconds 0: one call each
  assert interleaved[0] is False
  rates = [re.search(r" train=([0-9.]+)([kMG]?)step/s", p) for p in postfixes]
  assert postfixes and all(r and float(r.group(1)) > 0 for r in rates), [p for p, r in zip(postfixes, rates) if not r]
  mine, theirs = read_metrics(tmp_path / "interleaved"), read_metrics(tmp_path / "blocking")
  for kind in ("train", "eval"):
    assert [r["env_steps"] for r in mine[kind]] == [r["env_steps"] for r in theirs[kind]]
    assert untimed(mine[kind], WALL_CLOCK) == untimed(theirs[kind], WALL_CLOCK)
  assert [r["env_steps"] for r in mine["eval"]] == [0, 80, 160, 240]


def test_a_checkpoint_is_written_after_the_evaluations_of_its_steps_are_logged(tmp_path, monkeypatch):
  """An interleaved evaluation never trails a checkpoint, so a resumed run misses none of them."""
  from ctc_jax.run import checkpoint, runner as runner_module
  saves, save = [], checkpoint.Checkpointer.save

  def recording_save(self, state, *a, **kw):
    logged = {r["env_steps"] for r in read_metrics(tmp_path, kinds=("eval",))["eval"]}
    saves.append((int(np.asarray(state.env_steps)), logged))
    return save(self, state, *a, **kw)

  monkeypatch.setattr(runner_module, "Pacer", _TwoPerCall)
  monkeypatch.setattr(checkpoint.Checkpointer, "save", recording_save)
  setup = _setup(tmp_path)
  setup.args = dataclasses.replace(setup.args, run=dataclasses.replace(setup.run, checkpoint_every=1))
  assert run(setup) == 0
  assert [step for step, _ in saves] == [80, 160, 240, 240]  # every chunk, and the end
  for step, logged in saves:
    assert set(range(0, step + 1, 80)) <= logged, (step, logged)


def test_ctrl_c_abandons_the_evaluation_in_progress_and_saves_the_training_done(tmp_path, monkeypatch):
  """SIGINT at the first training call, while the untrained policy's evaluation is interleaved:
  the evaluation is abandoned and logged so, the 2 iterations done are logged and saved, exit 130."""
  import os
  import signal
  from ctc_jax.run import runner as runner_module

  class Bar(runner_module.tqdm):
    def update(self, n=1):
      super().update(n)
      if self.n == n:
        os.kill(os.getpid(), signal.SIGINT)

  monkeypatch.setattr(runner_module, "Pacer", _TwoPerCall)
  monkeypatch.setattr(runner_module, "tqdm", Bar)
  setup = _setup(tmp_path)
  setup.args = dataclasses.replace(setup.args, run=dataclasses.replace(setup.run, progress=True))
  assert run(setup) == 130
  metrics = read_metrics(tmp_path, kinds=("train", "eval", "event"))
  assert metrics["eval"] == []
  abandoned = [r for r in metrics["event"] if r["event"] == "evaluation abandoned (interrupt)"]
  assert [(r["env_steps"], r["eval_decisions_done"]) for r in abandoned] == [(0, 0)]
  assert [r["env_steps"] for r in metrics["train"]] == [2 * TINY.num_envs]
  assert metrics["event"][-1]["event"] == "interrupted"
  assert metrics["event"][-1]["checkpoint_step"] == 2 * TINY.num_envs
  # no evaluation finished, so the policy of the state trained so far is written at the end
  assert metrics["event"][-1]["policy_env_steps"] == 2 * TINY.num_envs
  policy = flax.serialization.msgpack_restore((tmp_path / POLICY_FILE).read_bytes())
  assert float(np.asarray(policy["normalizer"]["count"])) > 1  # it has seen the 2 iterations' states (starts at ~0)


def test_donating_the_train_state_to_each_call_changes_no_logged_number(tmp_path):
  """The default donates the state (the replay is updated in place) and copies what outlives a
  call (the evaluated policy, a checkpoint in the background): the records of a run that copies
  the state at every call instead, checkpointing every chunk, are the same."""
  records = {}
  for donate in (True, False):
    setup = dataclasses.replace(_setup(tmp_path / str(donate)), donate_state=donate)
    setup.args = dataclasses.replace(setup.args, run=dataclasses.replace(setup.run, checkpoint_every=1))
    assert run(setup) == 0
    records[donate] = read_metrics(tmp_path / str(donate))
  for kind in ("train", "eval"):
    assert len(records[True][kind]) == 3 + (kind == "eval")
    assert untimed(records[True][kind], WALL_CLOCK) == untimed(records[False][kind], WALL_CLOCK)


def test_a_contextual_run_holds_each_episodes_delta_and_its_saved_policy_takes_delta(tmp_path, capsys):
  """--target-decision-dt-range through the runner: the budget's verdict and the logs are per
  decision against its own episode's Δ, and the saved policy acts at the Δ it is given."""
  from ctc_jax import saved
  from envs.state import EpisodeStats
  config = TINY.replace(target_decision_dt_range=(0.06, 0.15), dual_bins=2)
  assert run(_setup(tmp_path / "ctx", config)) == 0
  assert "budget of each episode, its Δ in [0.06, 0.15] s (mean decision time ≥ 0.97·Δ" in capsys.readouterr().out
  metrics = read_metrics(tmp_path / "ctx", kinds=("train", "eval"))
  assert all(r["decision_dt_ratio"] > 0 and r["lam_max"] >= r["lam"] for r in metrics["train"])
  assert all(r["eval_decision_dt_ratio"] >= 1 - 1e-4 for r in metrics["eval"])  # the deployed guard
  env = TrackingProbe("constrained")
  policy = saved.load(tmp_path / "ctx", env=env)
  obs, episode = np.linspace(-1.0, 1.0, env.observation_size, dtype=np.float32), EpisodeStats.zeros()
  short, long = (np.asarray(policy.act(obs, episode, target=t)) for t in (0.06, 0.15))
  assert short.shape == (env.action_size,) and not np.allclose(short, long)
  with pytest.raises(ValueError, match="give the target mean decision time"):
    policy.act(obs, episode)

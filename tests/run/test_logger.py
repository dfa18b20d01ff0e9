"""The run-directory pieces train.py is built from: the metrics logger and the curves plot."""

import json
import pathlib
import subprocess
import sys

import numpy as np

from ctc_jax.run.logger import RunLogger, read_metrics
from ctc_jax.run.plot import plot_run

ROOT = pathlib.Path(__file__).resolve().parents[2]


def test_logger_flushes_every_line_and_appends_on_resume(tmp_path):
  logger = RunLogger(tmp_path, {"env": "probe"}, tensorboard=False)
  logger.log("train", 100, {"episode_return": np.float32(1.5), "lam": float("nan")})
  # Readable before close: a run killed now loses nothing it logged.
  first = json.loads((tmp_path / "metrics.jsonl").read_text())
  assert first["episode_return"] == 1.5 and first["lam"] is None and first["env_steps"] == 100
  logger.log("train", 200, {"episode_return": 2.0})
  with open(tmp_path / "metrics.jsonl", "a") as f:
    f.write('{"kind": "train", "env_st')  # a line torn by a kill
  logger.close()
  with RunLogger(tmp_path, {"env": "probe"}, resume_step=100, tensorboard=False) as resumed:
    resumed.log("train", 200, {"episode_return": 3.0})  # the chunk after the checkpoint, again
  lines = (tmp_path / "metrics.jsonl").read_text().splitlines()
  assert len(lines) == 5 and json.loads(lines[3])["event"] == "resume"
  train = read_metrics(tmp_path)["train"]
  assert [(r["env_steps"], r["episode_return"]) for r in train] == [(100, 1.5), (200, 3.0)]


def test_plot_cli_draws_curves_for_a_run_directory(tmp_path):
  with RunLogger(tmp_path, {"env": "hopper", "env_config": {"mode": "constrained",
                                                            "target_decision_dt": 0.008}},
                 tensorboard=False) as logger:
    for i, steps in enumerate((0, 100, 200)):
      logger.log("eval", steps, {"eval_return": i, "eval_decisions": 10 + i,
                                 "eval_decision_dt": 0.01})
      if steps:
        logger.log("train", steps, {"episode_return": i, "episode_decisions": 5, "lam": 1.0 / i,
                                    "decision_dt": 0.009})
  result = subprocess.run([sys.executable, "-m", "ctc_jax.run.plot", str(tmp_path)], cwd=ROOT,
                          capture_output=True, text=True, timeout=120)
  assert result.returncode == 0, result.stderr
  assert (tmp_path / "curves.png").stat().st_size > 10_000
  assert plot_run(tmp_path, tmp_path / "other.png").exists()


def test_time_to_return_is_the_first_evaluation_every_seed_reached():
  from ctc_jax.run.logger import time_to_returns
  evals = [(100, 10.0, [500.0, 1500.0]), (200, 20.04, [1200.0, 1100.0]), (300, 30.0, [2100.0, 1900.0]),
           (400, 40.0, [2500.0, 2000.0])]
  assert time_to_returns(evals, (1000.0, 2000.0, 3000.0)) == {"1000": [200, 20.0], "2000": [400, 40.0]}
  assert time_to_returns([(100, 1.0, 3100.0)], (3000.0,)) == {"3000": [100, 1.0]}  # one seed: a scalar

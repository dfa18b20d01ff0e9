"""The paper's scripts (experiments/paper/) that turn runs into the committed results:
train_modes.py (a run that is cut short keeps its curves, policies and run record),
learning_speed.py (time to a threshold), claims.py (the modes compared at equal decisions) and
the figures' and checks' helpers."""

import csv
import json
import math
import pathlib

import flax.serialization
import jax
import numpy as np
import pytest

import claims
import learning_speed
import train_modes
from conftest import TINY_CLI_LEARNER
from train_modes import COLUMNS

ROOT = pathlib.Path(__file__).resolve().parent.parent


def _write_curves(path: pathlib.Path, rows: list[dict]) -> None:
  with open(path, "w", newline="") as f:
    writer = csv.DictWriter(f, COLUMNS)
    writer.writeheader()
    for r in rows:
      writer.writerow(r)


def test_learning_speed_first_reach_and_best(tmp_path):
  # mode mdp, 2 seeds x 4 chunks; evaluations at chunks 1 and 3 only.
  ev = {0: [None, 900.0, None, 1200.0], 1: [None, 1100.0, None, 800.0]}
  train = {0: [100.0, 500.0, 1300.0, 1000.0], 1: [50.0, 200.0, 300.0, 400.0]}
  rows = [dict(mode="mdp", seed=s, chunk=c, env_steps=100 * (c + 1), wall_seconds=10.0 * (c + 1),
               episode_return=train[s][c], eval_return="" if ev[s][c] is None else ev[s][c])
          for s in (0, 1) for c in range(4)]
  _write_curves(tmp_path / "curves_hopper_t.csv", rows)
  out = learning_speed.main(["--tag", "t", "--envs", "hopper", "--threshold", "hopper=1050",
                             "--results", str(tmp_path)])
  assert out["hopper"]["clock"] == "loop"  # no run record, no process_seconds
  r = out["hopper"]["thresholds"]["1050"]["mdp"]
  s0, s1 = r["seeds"]
  assert s0["eval_reach_s"] == 40.0 and s0["train_reach_s"] == 30.0
  assert s1["eval_reach_s"] == 20.0 and s1["train_reach_s"] is None
  assert (s0["best_eval"], s0["best_eval_s"], s0["final_eval"]) == (1200.0, 40.0, 1200.0)
  assert (s1["best_eval"], s1["best_eval_s"], s1["final_eval"]) == (1100.0, 20.0, 800.0)
  assert r["seeds_reached"] == 2 and r["first_seed_reach_s"] == 20.0
  assert r["train_seeds_reached"] == 1 and r["train_first_seed_reach_s"] == 30.0
  assert r["seed_mean_reach_s"] is None and r["best_seed_mean_eval"] == 1000.0  # mean 1000 at chunks 1 and 3
  saved = json.loads((tmp_path / "learning_speed_t.json").read_text())
  assert saved["results"]["hopper"]["thresholds"]["1050"]["mdp"]["first_seed_reach_s"] == 20.0
  # with a run record the clock adds the compile; with process_seconds it is the process's own
  (tmp_path / "run_hopper_t.json").write_text(json.dumps({"modes": {"mdp": {"compile_seconds": 100.0}}}))
  out = learning_speed.main(["--tag", "t", "--envs", "hopper", "--threshold", "hopper=1050,1150",
                             "--results", str(tmp_path)])
  assert out["hopper"]["clock"] == "loop+compile"
  assert out["hopper"]["thresholds"]["1050"]["mdp"]["first_seed_reach_s"] == 120.0
  assert out["hopper"]["thresholds"]["1150"]["mdp"]["seeds"][0]["eval_reach_s"] == 140.0
  _write_curves(tmp_path / "curves_hopper_t.csv", [{**r, "process_seconds": 1000.0 + r["wall_seconds"]} for r in rows])
  out = learning_speed.main(["--tag", "t", "--envs", "hopper", "--threshold", "hopper=1050",
                             "--results", str(tmp_path)])
  assert out["hopper"]["clock"] == "process"
  assert out["hopper"]["thresholds"]["1050"]["mdp"]["first_seed_reach_s"] == 1020.0


def test_claims_compare_the_modes_at_the_last_decision_count_all_have_evaluated(tmp_path):
  # mdp evaluated at 200 and 400 decisions, constrained at 200 and 300: the common point is 200.
  evals = {"mdp": {200: [10.0, 20.0, 30.0], 400: [99.0, 99.0, 99.0]},
           "constrained": {200: [40.0, 50.0, 60.0], 300: [0.0, 0.0, 0.0]}}
  last = {"mdp": 4, "constrained": 3}
  dt = {"mdp": 0.008, "constrained": 0.0072}  # constrained 0.9·Δ in every chunk
  rows = [dict(mode=m, seed=s, chunk=c, env_steps=100 * (c + 1), wall_seconds=c, episode_return=5.0 * s + c,
               decision_dt=dt[m], eval_return=evals[m].get(100 * (c + 1), [""] * 3)[s])
          for m in evals for s in range(3) for c in range(last[m])]
  _write_curves(tmp_path / "curves_hopper_t.csv", rows)
  out = claims.main(["--tag", "t", "--envs", "hopper", "--window", "2", "--results", str(tmp_path)])["hopper"]
  assert out["common_eval_decisions"] == 200.0
  c, m = out["modes"]["constrained"], out["modes"]["mdp"]
  assert c["eval_at_common"] == [40.0, 50.0, 60.0] and m["eval_at_common"] == [10.0, 20.0, 30.0]
  assert c["train_window"] == [0.5, 5.5, 10.5]  # chunks 0 and 1 (up to 200 decisions)
  assert c["chunks_below_0.97"] == c["chunks_after_quarter"] == 3 * 3 and m["chunks_below_0.97"] == 0
  test = out["tests"]["constrained_vs_mdp"]["eval"]
  assert test["t"] == pytest.approx(30.0 / math.sqrt(100.0 / 3 + 100.0 / 3)) and 0.0 < test["p"] < 0.05
  assert json.loads((tmp_path / "claims_t.json").read_text())["results"]["hopper"]["common_eval_decisions"] == 200.0
  # a ctc run evaluated only at 300 decisions: no count all three share, so each mode is shown at its
  # own last evaluation and each test runs at the last count its two modes share
  rows += [dict(mode="ctc", seed=s, chunk=c, env_steps=100 * (c + 1), wall_seconds=c, episode_return=1.0 + s,
                decision_dt=0.004, eval_return=[1.0, 2.0, 3.0][s] if c == 2 else "") for s in range(3) for c in range(3)]
  _write_curves(tmp_path / "curves_hopper_t.csv", rows)
  out = claims.main(["--tag", "t", "--envs", "hopper", "--window", "2", "--results", str(tmp_path)])["hopper"]
  assert out["common_eval_decisions"] is None and math.isnan(out["modes"]["mdp"]["eval_mean"])
  assert out["modes"]["mdp"]["last_eval_decisions"] == 400.0 and out["modes"]["mdp"]["eval_at_last"] == [99.0] * 3
  assert out["tests"]["constrained_vs_mdp"]["decisions"] == 200.0
  assert out["tests"]["constrained_vs_mdp"]["eval"]["t"] == pytest.approx(test["t"])
  assert out["tests"]["constrained_vs_ctc"]["decisions"] == 300.0


def test_claims_join_modes_from_several_tags_and_compare_training_at_the_end(tmp_path):
  # tag "a" (one card) has mdp and an old ctc; tag "b" (another card) has ctc and constrained and no
  # evaluation: ctc comes from "a" (the first tag that has it), constrained from "b"
  def rows(mode, returns, evaluated):
    return [dict(mode=mode, seed=s, chunk=c, env_steps=100 * (c + 1), wall_seconds=c, decision_dt=0.008,
                 episode_return=returns[s] + c, eval_return=returns[s] if evaluated and c == 3 else "")
            for s in range(3) for c in range(4)]
  _write_curves(tmp_path / "curves_hopper_a.csv", rows("mdp", [10.0, 20.0, 30.0], True) + rows("ctc", [0.0] * 3, True))
  _write_curves(tmp_path / "curves_hopper_b.csv", rows("ctc", [9.0] * 3, False) + rows("constrained", [40.0, 50.0, 60.0], False))
  (tmp_path / "run_hopper_a.json").write_text(json.dumps({"device": "gpu:NVIDIA H200", "modes": {"mdp": {}, "ctc": {}}}))
  (tmp_path / "run_hopper_b.json").write_text(json.dumps(
      {"device": "gpu:NVIDIA H100", "modes": {"constrained": {"device": "gpu:NVIDIA H100 80GB HBM3"}}}))
  with pytest.raises(SystemExit, match="need --name"):
    claims.main(["--tag", "a", "b", "--envs", "hopper", "--results", str(tmp_path)])
  out = claims.main(["--tag", "a", "b", "--name", "ab", "--envs", "hopper", "--window", "2",
                     "--results", str(tmp_path)])["hopper"]
  assert [(m, r["device"], r["tag"]) for m, r in out["modes"].items()] == [
      ("mdp", "gpu:NVIDIA H200", "a"), ("ctc", "gpu:NVIDIA H200", "a"), ("constrained", "gpu:NVIDIA H100 80GB HBM3", "b")]
  assert out["modes"]["ctc"]["eval_at_last"] == [0.0] * 3  # a's ctc, not b's
  assert out["common_eval_decisions"] is None and "eval" not in out["tests"]["constrained_vs_mdp"]
  test = out["tests"]["constrained_vs_mdp"]  # no common evaluation: the training episodes at 400
  assert test["trained_decisions"] == 400.0 and test["train_end_means"] == [52.5, 22.5]  # chunks 2 and 3
  assert test["train_window_end"]["t"] == pytest.approx(30.0 / math.sqrt(100.0 / 3 + 100.0 / 3))
  assert json.loads((tmp_path / "claims_ab.json").read_text())["tag"] == ["a", "b"]
  import curves
  assert curves.scale_modes("hopper", curves.load_modes("hopper", ("a", "b"), str(tmp_path))[1]).startswith(
      "hopper: mdp, ctc H200 [a]; constrained H100 [b];")
  # --pool-seeds: ctc in both tags gets the seeds of both (a's first), the other modes theirs alone
  out = claims.main(["--tag", "a", "b", "--name", "ab", "--pool-seeds", "--envs", "hopper", "--window", "2",
                     "--results", str(tmp_path)])["hopper"]
  ctc = out["modes"]["ctc"]
  assert ctc["train_window"] == [2.5] * 3 + [11.5] * 3 and len(out["modes"]["mdp"]["train_window"]) == 3
  assert ctc["tag"] == "a + b" and ctc["device"] == "gpu:NVIDIA H200 + gpu:NVIDIA H100"
  assert curves.card(ctc["device"]) == "H200 + H100"  # each machine named in the table, not the first
  # each run's loop and compile seconds, not the first run's for all
  (tmp_path / "run_hopper_a.json").write_text(json.dumps({"device": "gpu:NVIDIA H200", "modes": {
      "mdp": {}, "ctc": {"train_seconds": 45.0, "compile_seconds": 40.0}}}))
  (tmp_path / "run_hopper_b.json").write_text(json.dumps({"device": "cpu:cpu", "modes": {
      "ctc": {"train_seconds": 1486.0, "compile_seconds": 59.0}, "constrained": {}}}))
  out = claims.main(["--tag", "a", "b", "--name", "ab", "--pool-seeds", "--envs", "hopper", "--window", "2",
                     "--results", str(tmp_path)])["hopper"]
  assert out["modes"]["ctc"]["train_seconds_by_tag"] == [45.0, 1486.0]
  assert claims._loop_cell(out["modes"]["ctc"]) == "45 s + 1486 s (40 s + 59 s)"
  assert claims._loop_cell(out["modes"]["mdp"]) == "-" and "train_seconds_by_tag" not in out["modes"]["mdp"]
  assert curves.card("gpu:NVIDIA H200 + cpu:cpu + gpu:NVIDIA H200 80GB") == "H200 + CPU"
  assert ctc["eval_at_last"][:3] == [0.0] * 3 and all(math.isnan(x) for x in ctc["eval_at_last"][3:])


def test_learning_speed_refuses_bad_input(tmp_path):
  with pytest.raises(SystemExit):
    learning_speed.main(["--tag", "none", "--results", str(tmp_path)])
  with pytest.raises(SystemExit):
    learning_speed.main(["--tag", "t", "--threshold", "hopper:1000", "--results", str(tmp_path)])


def test_train_modes_refuses_bad_input_before_compiling(tmp_path, capsys):
  assert train_modes.main(["--max-minutes", "0", "--log-dir", str(tmp_path)]) == 2
  assert "max_minutes must be" in capsys.readouterr().err
  assert train_modes.main(["--num-seeds", "0", "--log-dir", str(tmp_path)]) == 2
  assert train_modes.main(["--resume", str(tmp_path)]) == 2
  (tmp_path / "hopper-t-ctc").mkdir()
  (tmp_path / "hopper-t-ctc" / "metrics.jsonl").write_text("")
  assert train_modes.main(["--tag", "t", "--log-dir", str(tmp_path)]) == 2  # the ctc run exists
  assert "already exists" in capsys.readouterr().err


def test_train_modes_cut_short_keeps_everything(tmp_path):
  """A wall budget smaller than one chunk stops the run after its first chunk: that chunk is
  evaluated, its row, the policy (on a seed axis) and the run record (stopped_early) are on disk,
  and --collect-only rewrites them from the run directory. One seed, on test_cli's tiny hopper
  learner, so its chunk and evaluation come from the compilation cache (several seeds in one
  process: test_runner)."""
  chunks = 4
  argv = ["--env", "hopper", "--modes", "constrained", "--num-seeds", "1", *TINY_CLI_LEARNER,
          "--total-env-steps", str(4 * 25 * chunks), "--eval-every-env-steps", "10000",
          "--max-minutes", "1e-6", "--no-progress", "--chunk-seconds", "0",
          "--tag", "tiny", "--out", str(tmp_path), "--log-dir", str(tmp_path / "runs")]
  assert train_modes.main(argv) == 0
  rows = list(csv.DictReader(open(tmp_path / "curves_hopper_tiny.csv")))
  assert [(r["mode"], r["seed"], r["chunk"]) for r in rows] == [("constrained", "0", "0")]
  assert all(r["eval_return"] and math.isfinite(float(r["eval_return"])) for r in rows)
  assert all(float(r["env_steps"]) == 100 and float(r["blowups"]) == 0 for r in rows)
  assert math.isfinite(float(rows[0]["lam"])) and float(rows[0]["decision_dt"]) > 0
  info = json.loads((tmp_path / "run_hopper_tiny.json").read_text())
  record = info["modes"]["constrained"]
  assert record["stopped_early"] and record["chunks_done"] == 1 and record["chunks_planned"] == chunks
  assert record["ended"] == "time budget reached"
  assert record["compile_seconds"] > 0 and info["device"].startswith("cpu")
  assert info["args"]["seeds"] == 1 and info["train_config"]["num_envs"] == 4
  assert info["args"]["modes"] == ["constrained"] and "mode" not in info["args"]  # no default mode named
  raw = flax.serialization.msgpack_restore((tmp_path / "policy_hopper_constrained_tiny.msgpack").read_bytes())
  leaves = [np.asarray(x) for x in jax.tree_util.tree_leaves(raw["actor_params"])]
  assert leaves and all(x.shape[0] == 1 and np.isfinite(x).all() for x in leaves)
  before = (tmp_path / "curves_hopper_tiny.csv").read_text()
  (tmp_path / "curves_hopper_tiny.csv").unlink()
  assert train_modes.main(argv + ["--collect-only"]) == 0
  assert (tmp_path / "curves_hopper_tiny.csv").read_text() == before
  # collected on another machine than the one that trained: the record names the one that trained
  config_path = tmp_path / "runs" / "hopper-tiny-constrained" / "config.json"
  config = json.loads(config_path.read_text())
  config["derived"].update(backend="gpu", device_kind="NVIDIA H200", jax="0.11.2")
  config_path.write_text(json.dumps(config))
  assert train_modes.main(argv + ["--collect-only"]) == 0
  info = json.loads((tmp_path / "run_hopper_tiny.json").read_text())
  assert info["device"] == "gpu:NVIDIA H200" and info["jax"] == "0.11.2" and "host" not in info
  # another mode committed earlier from elsewhere (no run directory here) survives a collect
  mdp_row = {**rows[0], "mode": "mdp", "eval_return": "123.5"}
  _write_curves(tmp_path / "curves_hopper_tiny.csv", rows + [mdp_row])
  info["modes"]["mdp"] = {"chunks_done": 7}
  info["device"] = "gpu:NVIDIA H100 80GB HBM3"
  (tmp_path / "run_hopper_tiny.json").write_text(json.dumps(info))
  assert train_modes.main(argv + ["--collect-only"]) == 0
  after = list(csv.DictReader(open(tmp_path / "curves_hopper_tiny.csv")))
  assert [(r["mode"], r["eval_return"]) for r in after if r["mode"] == "mdp"] == [("mdp", "123.5")]
  assert [r for r in after if r["mode"] == "constrained"] == rows
  info = json.loads((tmp_path / "run_hopper_tiny.json").read_text())
  assert info["modes"]["mdp"] == {"chunks_done": 7} and info["kept_modes"] == ["mdp"]
  assert info["device"] == "gpu:NVIDIA H100 80GB HBM3 + gpu:NVIDIA H200"


def test_figure_scale_line_names_machine_and_scale(tmp_path, monkeypatch):
  import curves
  monkeypatch.setattr(curves, "RESULTS", str(tmp_path))
  assert curves.scale("hopper", "t") == ""  # no run record: no line
  (tmp_path / "run_hopper_t.json").write_text(json.dumps(
      {"device": "gpu:NVIDIA H200", "host": "x86_64, 16 CPUs", "args": {"seeds": 3, "num_envs": 256, "physics": "fast"},
       "train_config": {"updates_per_step": 32}}))
  assert curves.scale("hopper", "t") == ("hopper: gpu:NVIDIA H200 (host x86_64, 16 CPUs), 3 seeds x 256 envs, "
                                         "G=32, physics fast (TF32 products)")  # recorded before the option
  (tmp_path / "run_hopper_t.json").write_text(json.dumps(
      {"device": "gpu:NVIDIA H100 80GB HBM3", "host": "x86_64, 16 CPUs",
       "args": {"seeds": 3, "num_envs": 256, "physics": "exact", "matmul_precision": "highest"},
       "train_config": {"updates_per_step": 32}}))
  assert curves.scale("hopper", "t").endswith("physics exact (float32 products)")
  (tmp_path / "run_hopper_t.json").write_text(json.dumps(
      {"device": "cpu", "args": {"seeds": 2, "num_envs": 16, "physics": "exact"}, "train_config": {"updates_per_step": 8}}))
  assert curves.scale("hopper", "t").endswith("G=8, physics exact")  # a CPU has no TF32


def test_compare_runs_counts_per_seed_tests_and_flags_a_confound(tmp_path):
  import compare_runs
  import envs
  target = envs.default_config("hopper").target_decision_dt
  # 8 chunks, the first quarter (2) not checked; A dips below 0.97·Δ in 3 checked chunks, B in none.
  runs = {"a": ([1.0, 0.5, 1.1, 0.9, 1.1, 0.95, 1.2, 0.9], 0.08, 5000, 800, [100.0, 200.0, 300.0]),
          "b": ([0.5, 1.1, 1.1, 1.0, 1.2, 1.1, 1.2, 1.0], 0.15, 10000, 10**6, [150.0, 250.0, 350.0])}
  for tag, (dts, margin, starts, buffer, returns) in runs.items():
    rows = [dict(mode="constrained", seed=0, chunk=c, env_steps=100 * (c + 1), lam=1.0,
                 decision_dt=d * target, eval_decision_dt=target if c >= 5 else "",
                 eval_return=returns[c - 5] if c >= 5 else "") for c, d in enumerate(dts)]
    _write_curves(tmp_path / f"curves_hopper_{tag}.csv", rows)
    (tmp_path / f"run_hopper_{tag}.json").write_text(json.dumps({"train_config": {
        "seed": 3, "dual_margin": margin, "learning_starts": starts, "gamma": 0.99,
        "buffer_size": buffer, "total_env_steps": 800}}))
  out = compare_runs.main(compare_runs.Args(a=("hopper:a",), b=("hopper:b",), name="t", results=tmp_path))
  (ra,), (rb,) = out["a"], out["b"]
  assert (ra["seed"], ra["chunks_below"], ra["chunks_checked"]) == (3, 3, 6)
  assert rb["chunks_below"] == 0 and math.isclose(rb["worst"], 1.0)
  assert ra["return_last"] == 200.0 and rb["return_last"] == 250.0
  assert out["chunks_below"]["a_total"] == 3 and out["chunks_below"]["U"] == 0.0
  # gamma equal, the seed ignored, both buffers hold the whole run: only two settings differ
  assert set(out["differs"]) == {"dual_margin", "learning_starts"}
  assert out["confounds"] == ["learning_starts"]
  assert (tmp_path / "compare_t.json").exists()
  with pytest.raises(SystemExit, match="pair by position"):
    compare_runs.main(compare_runs.Args(a=("hopper:a",), b=("hopper:b", "hopper:a"), name="t", results=tmp_path))
  for spec, message in (("hopper-a", "a run is env:tag"), ("hopper:missing", "needs"),
                        ("walker2d:a", "needs")):
    with pytest.raises(SystemExit, match=message):
      compare_runs.main(compare_runs.Args(a=(spec,), b=("hopper:b",), name="t", results=tmp_path))
  with pytest.raises(SystemExit, match="no 'mdp' rows"):
    compare_runs.main(compare_runs.Args(a=("hopper:a",), b=("hopper:b",), name="t", mode="mdp",
                                        results=tmp_path))


def test_budget_check_pools_consecutive_chunks():
  import budget
  # 8 chunks, the first 2 not checked; pairs (0.9, 1.1), (0.9, 1.1), (1.0, 0.8) after them
  dts = np.array([[0.5, 0.5, 0.9, 1.1, 0.9, 1.1, 1.0, 0.8]])
  table = {"decision_dt": dts, "eval_decision_dt": np.full_like(dts, np.nan),
           "eval_return": np.full_like(dts, np.nan), "lam": np.ones_like(dts)}
  (one,) = budget.check(table, 1.0)["seeds"]
  assert (one["on_policy_chunks_below"], one["chunks_checked"]) == (3, 6)
  pooled = budget.check(table, 1.0, pool=2)
  (two,) = pooled["seeds"]
  assert pooled["pool"] == 2 and (two["on_policy_chunks_below"], two["chunks_checked"]) == (1, 3)
  assert math.isclose(two["on_policy_min"], 0.9)
  (four,) = budget.check(table, 1.0, pool=4)["seeds"]  # one block of 4, the trailing 2 dropped
  assert four["chunks_checked"] == 1 and four["on_policy_chunks_below"] == 0
  with pytest.raises(ValueError, match="pool"):
    budget.check(table, 1.0, pool=0)


def test_policy_transfer_refuses_an_unknown_simulator_before_running(tmp_path):
  import policy_transfer
  args = policy_transfer.Args(env="hopper", tag="gpu_h200_1m", simulators=("exact", "turbo"),
                              out=str(tmp_path / "t.json"))
  with pytest.raises(SystemExit, match="simulator 'turbo': unknown physics profile 'turbo'"):
    policy_transfer.main(args)
  assert not (tmp_path / "t.json").exists()
  run = json.loads((ROOT / "experiments/results/run_hopper_gpu_h200_1m.json").read_text())
  env = policy_transfer.simulator_env(run, args, "exact")
  assert env.config.physics == "exact" and env.config.backend == "jax"
  import importlib.util
  if importlib.util.find_spec("warp") is None:
    with pytest.raises(ValueError, match="needs the optional warp-lang"):
      policy_transfer.simulator_env(run, args, "warp_fast")
  else:
    warp = policy_transfer.simulator_env(run, args, "warp_fast")
    assert (warp.config.physics, warp.config.backend, warp.config.max_worlds) == ("fast", "warp", 1)


def test_policy_transfer_pooled_interval_and_verdicts():
  """Pooled over seeds: one seed reduces to Welch's interval; with several, the mean of the per-seed
  differences and the variance of that mean; the one-sided verdict reads only the lower side."""
  import policy_transfer
  import transfer_stats as pt
  rng = np.random.default_rng(0)
  a, b = rng.normal(size=(1, 10)), 2 * rng.normal(size=(1, 7))
  assert np.allclose(pt.pooled_interval(a, b)[:3], pt.welch_interval(a[0], b[0]))
  sim = np.array([[10.0, 12.0, 14.0], [100.0, 104.0, 108.0]])
  base = np.array([[9.0, 11.0, 13.0], [96.0, 100.0, 104.0]])
  diff, half, dof = pt.pooled_interval(sim, base)
  se = math.sqrt((4 / 3 + 16 / 3) * 2 / 4)  # per-seed variances 4 and 16, 3 episodes, 2 seeds
  parts = np.array([4, 16, 4, 16]) / 3 / 4
  assert diff == pytest.approx(2.5)
  assert dof == pytest.approx(parts.sum() ** 2 / np.sum(parts ** 2 / 2))
  assert half == pytest.approx(stats_t(0.975, dof) * se)
  row = pt.pooled_comparison(sim, base, margin=0.10)
  assert row["bound"] == pytest.approx(0.1 * base.mean())
  assert row["within"] == "not established" and row["no_worse"] == "holds"  # 2.5 ± 4.5 vs ±5.55
  assert pt.no_worse(-10.0, 2.0, 5.0) == "fails" and pt.no_worse(-4.0, 0.5, 5.0) == "holds"
  assert pt.no_worse(-4.0, 2.0, 5.0) == "not established"
  assert pt.no_worse(0.0, math.nan, 5.0) == "not established"
  out = {"trained_with": "fast", "simulators": {"fast": {"eval_return": base.tolist()},
                                                "exact": {"eval_return": sim.tolist()}}}
  policy_transfer.compare(out, margin=0.10)
  assert out["pooled"]["exact"] == row and [r["seed"] for r in out["comparisons"]["exact"]] == [0, 1]


def stats_t(level: float, dof: float) -> float:
  from scipy import stats
  return float(stats.t.ppf(level, dof))


def test_policy_transfer_episode_seed_keeps_the_committed_episodes_and_draws_disjoint_ones():
  """Episode seed 0 gives the committed runs' episodes; another gives new ones in both simulators."""
  import policy_transfer as pt
  committed = jax.random.split(jax.random.PRNGKey(30_000), 6).reshape(2, 3, -1)
  assert np.array_equal(pt.mjx_keys(0, 2, 3), committed)
  fresh = pt.mjx_keys(1, 2, 3).reshape(6, -1)
  assert not {tuple(k) for k in np.asarray(fresh)} & {tuple(k) for k in np.asarray(committed.reshape(6, -1))}
  assert pt.gym_seed(0, 2, 5) == 40_000 + 2 * 1000 + 5
  old = {pt.gym_seed(0, s, e) for s in range(3) for e in range(1000)}
  new = {pt.gym_seed(1, s, e) for s in range(3) for e in range(1000)}
  assert len(new) == 3000 and not old & new
  with pytest.raises(ValueError, match="at most 1000 Gymnasium episodes"):
    pt.gym_seed(0, 0, 1000)


def test_fig3_fig5_statistics_take_an_episode_as_the_unit():
  """Per episode the mean δ in contact and in flight (NaN where it has none); per seed a Wilcoxon
  test over its episodes; over seeds a sign test."""
  import fig3_fig5
  rng = np.random.default_rng(0)
  seeds, episodes, decisions = 2, 8, 6
  contact = np.tile([True, True, False, False, True, False], (seeds, episodes, 1))
  sim_dt = np.where(contact, 0.002, 0.001) + 1e-5 * rng.random((seeds, episodes, decisions))
  sim_dt[1] = np.where(contact[1], 0.001, 0.002)  # seed 1 the other way round
  alive = np.ones_like(contact)
  alive[1, 0, 2:] = False  # seed 1, episode 0: only contact decisions while alive
  out = fig3_fig5.contact_stats(sim_dt, contact, alive)
  assert np.isnan(out["per_episode"]["flight_ms"][1][0])
  assert out["per_episode"]["contact_decisions"][0][0] == 3 and out["per_episode"]["flight_decisions"][1][0] == 0
  first, second = out["per_seed"]
  assert first["episodes_with_both"] == 8 and second["episodes_with_both"] == 7
  assert first["longer_in_contact"] == 8 and first["wilcoxon_p"] == pytest.approx(2 / 2 ** 8)
  assert first["difference_ms"] == pytest.approx(1.0, abs=1e-2)
  assert second["difference_ms"] == pytest.approx(-1.0) and second["longer_in_contact"] == 0
  over = out["over_seeds"]
  assert {k: over[k] for k in ("seeds", "longer_in_contact", "sign_test_p")} == {
      "seeds": 2, "longer_in_contact": 1, "sign_test_p": 1.0}
  assert np.isnan(over["wilcoxon_p"])  # too few seeds for a test over them


def test_fig3_fig5_pools_the_seeds_of_several_runs(tmp_path):
  """--pool joins the per-seed rows of several runs' statistics files and tests over all their
  seeds (sign test and Wilcoxon of the seed means, whole episodes and each steady phase); runs
  with different episodes per seed are refused."""
  import json
  import fig3_fig5
  from scipy import stats

  def run(tag, diffs, episodes=16):
    rows = [{"seed": i, "difference_ms": d} for i, d in enumerate(diffs)]
    trimmed = [{"seed": i, "difference_ms": d + 0.5} for i, d in enumerate(diffs)]
    (tmp_path / f"fig3_fig5_stats_{tag}.json").write_text(json.dumps(
        {"tag": tag, "episodes": episodes, "device": "cpu", "per_seed": rows,
         "steady_phase": [{"window_seconds": 1.0, "per_seed": trimmed}]}))

  run("a", [1.0, 0.5, -0.2])
  run("b", [0.8, 1.5, 0.3, 0.9])
  out = fig3_fig5.pool_stats(["a", "b"], "ab", results=str(tmp_path))
  assert [(r["tag"], r["seed"]) for r in out["per_seed"]] == [("a", 0), ("a", 1), ("a", 2),
                                                              ("b", 0), ("b", 1), ("b", 2), ("b", 3)]
  o = out["over_seeds"]
  assert (o["seeds"], o["longer_in_contact"]) == (7, 6)
  assert o["sign_test_p"] == pytest.approx(2 * 8 / 2 ** 7)  # 6 or more of 7, two-sided
  assert o["wilcoxon_p"] == pytest.approx(stats.wilcoxon([1.0, 0.5, -0.2, 0.8, 1.5, 0.3, 0.9]).pvalue)
  assert out["steady_phase"][0]["over_seeds"]["longer_in_contact"] == 7
  assert json.loads((tmp_path / "fig3_fig5_stats_ab.json").read_text())["tags"] == ["a", "b"]
  run("c", [1.0], episodes=8)
  with pytest.raises(SystemExit, match="different episodes"):
    fig3_fig5.pool_stats(["a", "c"], "ac", results=str(tmp_path))
  run("d", [0.4])  # written before the steady phases: pooled over whole episodes only
  old = json.loads((tmp_path / "fig3_fig5_stats_d.json").read_text())
  del old["steady_phase"]
  (tmp_path / "fig3_fig5_stats_d.json").write_text(json.dumps(old))
  out = fig3_fig5.pool_stats(["a", "d"], "ad", results=str(tmp_path))
  assert out["over_seeds"]["seeds"] == 4 and out["steady_phase"] == []
  with pytest.raises(SystemExit, match="missing"):
    fig3_fig5.pool_stats(["a", "nope"], "an", results=str(tmp_path))


def test_fig3_fig5_steady_phase_leaves_out_the_start_and_a_fall_only():
  """The steady phase drops each episode's first window and, where the episode fell, its last
  window; an episode that reached the horizon keeps its end. The length correlation is per seed."""
  import fig3_fig5
  dt = 0.25
  time = np.tile(np.arange(16) * dt, (1, 2, 1))  # 2 episodes of decisions every 0.25 s
  alive = np.ones_like(time, bool)
  alive[0, 0, 12:] = False  # episode 0 falls at 3 s; episode 1 reaches the horizon of 4 s
  ends = np.array([[3.0, 4.0]])
  steady = fig3_fig5.steady_phase(time, alive, ends, horizon=4.0, window=1.0)
  assert np.flatnonzero(steady[0, 0]).tolist() == [4, 5, 6, 7]  # 1 s <= t < 3 s - 1 s
  assert np.flatnonzero(steady[0, 1]).tolist() == list(range(4, 16))  # 1 s <= t, its end kept
  per_episode = {"contact_ms": [[3.0, 2.0, 1.0, np.nan]], "flight_ms": [[1.0, 1.0, 1.0, 1.0]]}
  (corr,) = fig3_fig5.length_correlation(np.array([[1.0, 2.0, 3.0, 4.0]]), per_episode)
  assert corr["rho"] == pytest.approx(-1.0)  # the NaN episode is left out


@pytest.mark.parametrize("serial", ["0", "1"])
def test_device_paper_runs_modes_at_once_or_one_after_another(tmp_path, serial):
  """device_paper.sh starts one train_modes.py process per mode, all at once, or in turn under
  SERIAL=1 (each under its own limits), and archives each mode's results: run with stand-ins for
  python and nvidia-smi that log when each process starts and ends."""
  import os
  import subprocess
  stub, out, log = tmp_path / "bin", tmp_path / "out", tmp_path / "spans.txt"
  stub.mkdir()
  out.mkdir()
  (stub / "python").write_text(
      "#!/bin/bash\nfor a in \"$@\"; do [ \"$prev\" = --modes ] && mode=$a; prev=$a; done\n"
      f"echo \"start $mode $(date +%s.%N)\" >> {log}\nsleep 0.6\n"
      f"echo \"end $mode $(date +%s.%N)\" >> {log}\n")
  (stub / "nvidia-smi").write_text("#!/bin/bash\necho 'GPU 0: NVIDIA H100 80GB HBM3'\n")
  for f in stub.iterdir():
    f.chmod(0o755)
  env = dict(os.environ, PATH=f"{stub}:{os.environ['PATH']}", OUT=str(out), ENV="ant",
             MODES="ctc constrained", SERIAL=serial, COLLECT="0", TRAIN_S="20")
  subprocess.run(["bash", str(ROOT / "experiments" / "paper" / "device_paper.sh")], env=env, check=True,
                 cwd=ROOT, timeout=60)
  spans = {}
  for line in log.read_text().split("\n")[:-1]:
    what, mode, t = line.split()
    spans.setdefault(mode, {})[what] = float(t)
  assert sorted(spans) == ["constrained", "ctc"]
  overlap = spans["ctc"]["end"] > spans["constrained"]["start"]
  assert overlap == (serial == "0")
  assert {p.name for p in out.iterdir()} == {"ctc.tgz", "constrained.tgz", "logs"}
  assert "ctc rc=0" in (out / "logs" / "ctc.log").read_text()


def test_device_learning_runs_each_env_and_mode_in_turn_and_keeps_what_finished(tmp_path):
  """device_learning.sh runs bench_learning.py once per (env, mode), in order, with the recipe's
  label and the extra options after ``--``, and copies the benchmark's JSON and each run's log
  (with its exit code) under $OUT after each run: stand-ins for python and nvidia-smi."""
  import os
  import subprocess
  stub, out, work, calls = tmp_path / "bin", tmp_path / "out", tmp_path / "work", tmp_path / "calls.txt"
  stub.mkdir()
  (stub / "python").write_text(
      f"#!/bin/bash\necho \"$*\" >> {calls}\nmkdir -p {work}/learning\n"
      f"echo '{{\"rows\": []}}' > {work}/learning/learning_gpu_h100.json\n")
  (stub / "nvidia-smi").write_text("#!/bin/bash\necho 'GPU 0: NVIDIA H100 80GB HBM3'\n")
  for f in stub.iterdir():
    f.chmod(0o755)
  env = dict(os.environ, PATH=f"{stub}:{os.environ['PATH']}", OUT=str(out), WORK=str(work),
             ENVS="hopper ant", MODES="mdp constrained", LABEL="fast_256", OPTIONS="--num-envs 256")
  subprocess.run(["bash", str(ROOT / "experiments" / "benchmarks" / "device_learning.sh")], env=env,
                 check=True, cwd=ROOT, timeout=60)
  lines = calls.read_text().splitlines()
  assert [(l.split("--envs ")[1].split()[0], l.split("--modes ")[1].split()[0]) for l in lines] == [
      ("hopper", "mdp"), ("hopper", "constrained"), ("ant", "mdp"), ("ant", "constrained")]
  assert all("--recipe fast_256" in l and l.endswith("-- --recipe fast --num-envs 256") for l in lines)
  assert {p.name for p in out.iterdir()} == {"gpu.txt", "learning_gpu_h100.json"} | {
      f"fast_256_{e}_{m}.log" for e in ("hopper", "ant") for m in ("mdp", "constrained")}
  assert "ant constrained rc=0" in (out / "fast_256_ant_constrained.log").read_text()


def test_device_contextual_trains_each_part_and_brings_back_what_the_sweep_loads(tmp_path):
  """device_contextual.sh: the contextual run over RANGE, or one specialist per Δ, each on the same
  budget, and each run's config.json and policy.msgpack under $OUT/<run>/: stand-ins for python
  and nvidia-smi."""
  import os
  import subprocess
  stub, out, work, calls = tmp_path / "bin", tmp_path / "out", tmp_path / "work", tmp_path / "calls.txt"
  stub.mkdir()
  (stub / "python").write_text(
      f"#!/bin/bash\necho \"$*\" >> {calls}\nname=$(echo \"$*\" | sed 's/.*--run-name \\([^ ]*\\).*/\\1/')\n"
      f"mkdir -p {work}/contextual_runs/$name\necho '{{}}' > {work}/contextual_runs/$name/config.json\n"
      f"echo p > {work}/contextual_runs/$name/policy.msgpack\n")
  (stub / "nvidia-smi").write_text("#!/bin/bash\necho 'GPU 0: NVIDIA H100 80GB HBM3'\n")
  for f in stub.iterdir():
    f.chmod(0o755)
  script = str(ROOT / "experiments" / "paper" / "device_contextual.sh")
  base = dict(os.environ, PATH=f"{stub}:{os.environ['PATH']}", OUT=str(out), WORK=str(work), STEPS="1000")
  subprocess.run(["bash", script], env={**base, "PART": "contextual", "RANGE": "0.004 0.016"},
                 check=True, cwd=ROOT, timeout=60)
  subprocess.run(["bash", script], env={**base, "PART": "specialists", "SPECIALISTS": "0.004 0.016"},
                 check=True, cwd=ROOT, timeout=60)
  lines = calls.read_text().splitlines()
  assert len(lines) == 3 and all("--total-env-steps 1000" in line for line in lines)
  assert "--target-decision-dt-range 0.004 0.016" in lines[0]
  assert "--target-decision-dt 0.004" in lines[1] and "--target-decision-dt 0.016" in lines[2]
  for name in ("contextual", "spec_0.004", "spec_0.016"):
    assert {p.name for p in (out / name).iterdir()} == {"config.json", "policy.msgpack"}
    assert f"{name} rc=0" in (out / f"{name}.log").read_text()

"""Fault injection: checkpoints that prove their integrity, saves that fail safely, SIGTERM, and
refusals that leave nothing behind (on the probe env, and train.py with the suite's tiny config)."""

from __future__ import annotations

import dataclasses
import errno
import hashlib
import json
import pathlib
import signal
import time

import jax
import numpy as np
import pytest

from ctc_jax.run import checkpoint
from ctc_jax.run.checkpoint import MANIFEST, Checkpointer, SaveError, resolved_config
from ctc_jax.run.logger import read_metrics
from ctc_jax.run.runner import run
from test_checkpoint import TINY, trained  # noqa: F401 - the fixture, one compilation for both
from test_cli import TINY as TINY_CLI, _lines, _run, _signal_after_first_chunk
from test_runner import _setup

@pytest.fixture(scope="module")
def states(trained):  # noqa: F811 - test_checkpoint's fixture
  env, _, state0, state1, state2, _ = trained
  return env, state0, state1, state2


def _saved(tmp_path, env, *states) -> pathlib.Path:
  with Checkpointer(tmp_path / "ckpt", resolved_config(TINY, env)) as ckpt:
    for state in states:
      ckpt.save(state, wait=True)
  return tmp_path / "ckpt"


def _restore(directory, env, target):
  lines = []
  with Checkpointer(directory, resolved_config(TINY, env)) as ckpt:
    restored, step = ckpt.restore_newest_readable(target, warn=lines.append)
    steps = ckpt.all_steps()
  return restored, step, steps, lines


def _largest_file(step_dir: pathlib.Path) -> pathlib.Path:
  return max((p for p in step_dir.rglob("*") if p.is_file() and p.name != MANIFEST),
             key=lambda p: p.stat().st_size)


def test_every_committed_checkpoint_has_a_manifest_of_its_files(states, tmp_path):
  env, _, state1, _ = states
  directory = _saved(tmp_path, env, state1)
  entries = json.loads((directory / "80" / MANIFEST).read_text())
  files = [p for p in (directory / "80").rglob("*") if p.is_file() and p.name != MANIFEST]
  assert sorted(entries) == sorted(str(p.relative_to(directory / "80")) for p in files) and files
  path = _largest_file(directory / "80")
  assert entries[str(path.relative_to(directory / "80"))] == [
      path.stat().st_size, hashlib.sha256(path.read_bytes()).hexdigest()]


def test_flipped_bytes_fall_back_to_the_newest_intact_checkpoint(states, tmp_path):
  env, state0, state1, state2 = states
  directory = _saved(tmp_path, env, state1, state2)
  path = _largest_file(directory / "160")
  data = bytearray(path.read_bytes())
  middle = len(data) // 2
  data[middle:middle + 64] = bytes(b ^ 0xFF for b in data[middle:middle + 64])
  path.write_bytes(bytes(data))
  restored, step, steps, lines = _restore(directory, env, state0)
  assert step == 80 and steps == [80]
  for a, b in zip(jax.tree.leaves(state1), jax.tree.leaves(restored)):
    np.testing.assert_array_equal(a, b)
  assert len(lines) == 2 and "differs from its manifest" in lines[0] and "trying an older one" in lines[0]
  assert lines[1].startswith("moved the unreadable checkpoint 160 to ")
  assert all("\n" not in line and "bound method" not in line for line in lines)


def test_a_missing_manifest_falls_back_to_the_newest_intact_checkpoint(states, tmp_path):
  env, state0, state1, state2 = states
  directory = _saved(tmp_path, env, state1, state2)
  (directory / "160" / MANIFEST).unlink()
  _, step, steps, lines = _restore(directory, env, state0)
  assert step == 80 and steps == [80] and "no manifest" in lines[0]


def _failing_writes(monkeypatch, good: int):
  """``write_manifest`` raises ENOSPC after ``good`` calls: a disk that fills during a save."""
  calls = []
  real = checkpoint.write_manifest

  def write(step_dir):
    calls.append(step_dir)
    if len(calls) > good:
      raise OSError(errno.ENOSPC, "No space left on device")
    real(step_dir)
  monkeypatch.setattr(checkpoint, "write_manifest", write)


def test_a_save_that_fails_in_the_background_is_raised_at_the_next_call_naming_the_last_good(
    states, tmp_path, monkeypatch):
  env, state0, state1, state2 = states
  _failing_writes(monkeypatch, good=1)
  with Checkpointer(tmp_path / "ckpt", resolved_config(TINY, env)) as ckpt:
    ckpt.save(state1, wait=True)
    ckpt.save(state2)  # fails in the background
    deadline = time.monotonic() + 60
    while ckpt.failure is None and time.monotonic() < deadline:
      time.sleep(0.01)
    assert ckpt.failure == (f"saving checkpoint 160 failed (OSError: [Errno 28] No space left on "
                            f"device); the last good checkpoint is 80 in {tmp_path / 'ckpt'}")
    with pytest.raises(SaveError, match="saving checkpoint 160 failed"):
      ckpt.save(state2.replace(env_steps=state2.env_steps + 80))
  monkeypatch.undo()
  _, step, _, _ = _restore(tmp_path / "ckpt", env, state0)
  assert step == 80  # the last good one is intact; the torn one is not restored


def test_a_failed_save_stops_the_run_at_once_with_its_checkpoints_intact(tmp_path, monkeypatch):
  _failing_writes(monkeypatch, good=1)
  setup = _setup(tmp_path / "run", config=TINY.replace(total_env_steps=4 * 20 * 6))
  setup.args = dataclasses.replace(setup.args, run=dataclasses.replace(setup.run, checkpoint_every=1))
  with pytest.raises(SaveError, match=r"saving checkpoint 160 failed \(OSError: \[Errno 28\].*last good checkpoint is 80"):
    run(setup)
  records = read_metrics(tmp_path / "run", kinds=("train", "event"))
  # checkpoint 160 failed while chunk 3 ran: the run stopped after that call, logged or not
  assert [r["env_steps"] for r in records["train"]] in ([80, 160], [80, 160, 240])
  assert any(r["event"] == "error" and "saving checkpoint 160 failed" in r["error"] for r in records["event"])


def test_sigterm_saves_prints_the_resume_hint_and_exits_143(tmp_path):
  result = _signal_after_first_chunk(tmp_path / "term", signal.SIGTERM, "--env", "hopper", *TINY_CLI,
                                     "--total-env-steps", str(10**7), "--eval-every-env-steps", "0")
  out, err = result.stdout, result.stderr
  assert result.returncode == 143, err[-3000:]
  assert "SIGTERM: stopping after the call in flight" in err and "Traceback" not in err
  assert f"resume with: python train.py --resume {tmp_path / 'term'}" in out
  records = _lines(tmp_path / "term")
  assert records[-1]["event"] == "interrupted"
  assert str(records[-1]["checkpoint_step"]) in [p.name for p in (tmp_path / "term" / "checkpoints").iterdir()]


@pytest.mark.parametrize("argv,message", [
    (["--actor-hidden", "-5"], "actor_hidden must be one or more layer sizes >= 1, got (-5,)"),
    (["--critic-hidden", "0"], "critic_hidden must be one or more layer sizes >= 1, got (0,)"),
    (["--episode-seconds", "1e-6"], "episode_seconds=1e-06 s is shorter than one decision"),
    (["--mode", "bar"], "invalid choice 'bar' for argument '--mode'"),
    (["--num-envs", "abc"], "Error parsing --num-envs: invalid literal for int()"),
    (["--no-such-option", "1"], "Unrecognized options: --no-such-option, 1"),
    (["--n-step", "0"], "n_step must be >= 1"),
    (["--weight-decay", "-1"], "weight_decay must be a finite number >= 0"),
], ids=["negative-hidden", "zero-hidden", "episode-shorter-than-a-decision", "parser-choice",
        "parser-type", "parser-unknown", "zero-n-step", "negative-weight-decay"])
def test_bad_input_is_one_line_exit_2_and_leaves_no_directory(argv, message, tmp_path):
  result = _run(*argv, "--log-dir", str(tmp_path / "logs"), timeout=120)
  assert result.returncode == 2, result.stderr[-2000:]
  assert result.stderr.count("\n") == 1 and result.stderr.startswith("train.py: error:"), result.stderr
  assert message in result.stderr, result.stderr
  assert not (tmp_path / "logs").exists()


@pytest.mark.parametrize("where", ["file", "read-only"])
def test_a_log_dir_that_cannot_hold_the_run_is_refused_before_compiling(where, tmp_path, monkeypatch):
  from ctc_jax import cli
  from ctc_jax.run import setup
  blocker = tmp_path / "blocker"
  if where == "file":
    blocker.write_text("")
    log_dir, message = blocker / "runs", f"log_dir: {blocker} is a file, not a directory"
  else:
    blocker.mkdir()
    log_dir, message = blocker / "runs", f"log_dir: {blocker} is not writable"
    real = setup.os.access
    monkeypatch.setattr(setup.os, "access", lambda p, mode: False if pathlib.Path(p) == blocker else real(p, mode))
  args = cli.parse_args(["--log-dir", str(log_dir), "--preset", "cpu"])
  with pytest.raises(ValueError, match=message):
    setup.prepare(args)
  assert sorted(p.name for p in tmp_path.iterdir()) == ["blocker"] and not log_dir.exists()


def test_a_log_dir_without_room_for_two_checkpoints_is_refused(tmp_path, monkeypatch):
  from ctc_jax import cli
  from ctc_jax.run import setup
  monkeypatch.setattr(setup.shutil, "disk_usage", lambda p: type("Usage", (), {"free": 2**20})())
  args = cli.parse_args(["--log-dir", str(tmp_path / "runs"), "--preset", "cpu"])
  with pytest.raises(ValueError, match=r"log_dir: 1 MiB free under .*two checkpoints of this run need \d+ MiB"):
    setup.prepare(args)
  assert list(tmp_path.iterdir()) == []


def _tree(directory: pathlib.Path) -> dict[str, bytes]:
  return {str(p.relative_to(directory)): p.read_bytes() for p in sorted(directory.rglob("*")) if p.is_file()}


def test_a_refused_resume_leaves_the_run_directory_byte_identical(tmp_path):
  result = _run("--env", "hopper", *TINY_CLI, "--total-env-steps", "200", "--eval-every-env-steps", "0",
                "--log-dir", str(tmp_path), "--run-name", "r")
  assert result.returncode == 0, result.stderr[-3000:]
  for step_dir in (tmp_path / "r" / "checkpoints").iterdir():
    (step_dir / MANIFEST).unlink()  # no checkpoint proves itself: none can be restored
  before = _tree(tmp_path / "r")
  result = _run("--resume", str(tmp_path / "r"), "--total-env-steps", "400", timeout=300)
  assert result.returncode == 2, result.stderr[-3000:]
  assert "train.py: error: no checkpoint in" in result.stderr and "can be restored" in result.stderr
  assert _tree(tmp_path / "r") == before

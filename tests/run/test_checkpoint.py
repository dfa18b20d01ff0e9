"""Orbax checkpoints of the whole TrainState (on the probe env, so compiles stay cheap):
bit-for-bit resumption, refusal of incompatible configs and layouts, retention, a save killed
mid-write. Flipped bytes, missing manifests and failing saves: test_faults.py."""

import dataclasses
import os
import pathlib
import subprocess
import sys
import textwrap
import time

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ctc_jax import TrainConfig, make_train
from ctc_jax.run.checkpoint import CheckpointError, Checkpointer, check_compatible, resolved_config
from envs.probe import TrackingProbe

ROOT = pathlib.Path(__file__).resolve().parents[2]

TINY = TrainConfig.of(num_envs=4, total_env_steps=4 * 20 * 3, iterations_per_chunk=20, batch_size=16,
                      updates_per_step=2, buffer_size=400, learning_starts=40, actor_hidden=(16, 16),
                      critic_hidden=(16, 16), eval_envs=4)


@pytest.fixture(scope="module")
def trained():
  """init -> chunk 1 -> chunk 2 of the uninterrupted run, with the compiled chunk."""
  env = TrackingProbe("constrained")
  init, train_chunk, _ = make_train(TINY, env)
  chunk = jax.jit(train_chunk)
  state0 = jax.jit(init)(jax.random.PRNGKey(0))
  state1, _ = chunk(state0)
  state2, metrics2 = chunk(state1)
  return env, chunk, state0, state1, state2, jax.device_get(metrics2)


def test_restored_state_runs_the_next_chunk_bit_for_bit(trained, tmp_path):
  env, chunk, state0, state1, state2, metrics2 = trained
  with Checkpointer(tmp_path, resolved_config(TINY, env)) as ckpt:
    assert ckpt.save(state1) == 80
  with Checkpointer(tmp_path, resolved_config(TINY, env)) as ckpt:  # a fresh process's view
    restored = ckpt.restore(state0)
  for saved, loaded in zip(jax.tree.leaves(state1), jax.tree.leaves(restored)):
    assert saved.dtype == loaded.dtype
    np.testing.assert_array_equal(saved, loaded)
  resumed, metrics = chunk(restored)
  assert chunk._cache_size() == 1  # the restored state is the kind train_chunk was traced with
  for name, value in metrics2.items():
    np.testing.assert_array_equal(value, metrics[name], err_msg=name)
  for a, b in zip(jax.tree.leaves(state2), jax.tree.leaves(resumed)):
    np.testing.assert_array_equal(a, b)
  assert int(metrics["env_steps"]) == 160


def test_incompatible_config_is_refused_naming_each_field_old_to_new(trained, tmp_path):
  env, _, state0, state1, _, _ = trained
  with Checkpointer(tmp_path, resolved_config(TINY, env)) as ckpt:
    ckpt.save(state1, wait=True)
  other = TINY.replace(batch_size=8, critic_hidden=(32, 32), total_env_steps=10**6)
  with Checkpointer(tmp_path, resolved_config(other, TrackingProbe("ctc"))) as ckpt:
    with pytest.raises(ValueError) as info:
      ckpt.restore(state0)
  message = str(info.value)
  assert "3 field(s) differ" in message
  assert "train.sac.batch_size: 16 -> 8" in message
  assert "train.sac.critic_hidden: [16, 16] -> [32, 32]" in message
  assert "env_config.mode: 'constrained' -> 'ctc'" in message
  assert "total_env_steps" not in message  # the budget may change on resume


def test_budget_chunking_and_eval_envs_may_change_on_resume():
  env = TrackingProbe("constrained")
  stored = resolved_config(TINY, env)
  check_compatible(stored, resolved_config(dataclasses.replace(
      TINY, total_env_steps=10**7, iterations_per_chunk=7, eval_envs=32), env))
  with pytest.raises(ValueError, match=r"train.seed: 0 -> 1"):
    check_compatible(stored, resolved_config(TINY.replace(seed=1), env))
  with pytest.raises(ValueError, match=r"env_config.target_decision_dt: 0.1 -> 0.12"):
    check_compatible(stored, resolved_config(TINY, TrackingProbe(target_decision_dt=0.12)))


def test_a_checkpoint_of_another_format_or_without_a_field_of_today_is_refused_naming_it():
  env = TrackingProbe("constrained")
  stored = resolved_config(TINY, env)
  old_format = {**stored, "format": stored["format"] - 1}
  with pytest.raises(ValueError, match=r"written in format 5, this version reads format 6: it cannot resume"):
    check_compatible(old_format, resolved_config(TINY, env))
  del stored["train"]["sac"]["critic_bins"]  # written before the option existed
  with pytest.raises(ValueError, match=r"train.sac.critic_bins: '<missing>' -> 0"):
    check_compatible(stored, resolved_config(TINY, env))


def test_state_of_another_layout_is_refused_naming_the_leaf(trained, tmp_path):
  env, _, state0, state1, _, _ = trained
  with Checkpointer(tmp_path, resolved_config(TINY, env)) as ckpt:
    ckpt.save(state1, wait=True)
    other_code = state0.replace(iteration=jnp.zeros((2,), jnp.int32))
    with pytest.raises(ValueError, match=r"another layout.*iteration: \[\[\], 'int32'\] -> \[\[2\], 'int32'\]"):
      ckpt.restore(other_code)


def test_only_the_latest_checkpoints_are_kept(trained, tmp_path):
  env, _, state0, _, _, _ = trained
  with Checkpointer(tmp_path, resolved_config(TINY, env), keep=2) as ckpt:
    for steps in (80, 160, 240):
      ckpt.save(state0.replace(env_steps=jnp.asarray(steps, jnp.int32)))
    ckpt.wait()
    assert ckpt.all_steps() == [160, 240] and ckpt.latest_step() == 240


KILLED_SAVE = textwrap.dedent("""
    import sys, flax.struct, jax.numpy as jnp
    from ctc_jax.run.checkpoint import Checkpointer

    @flax.struct.dataclass
    class Big:
      env_steps: jnp.ndarray
      data: jnp.ndarray

    ckpt = Checkpointer(sys.argv[1], {"probe": 1})
    if sys.argv[2] == "first":
      ckpt.save(Big(jnp.int32(80), jnp.full((2**24,), 1.0)), wait=True)  # 64 MiB
      ckpt.close()
    else:
      ckpt.save(Big(jnp.int32(160), jnp.full((2**24,), 2.0)))
      print("saving", flush=True)
      ckpt.wait()
      print("saved", flush=True)
""")


@pytest.mark.parametrize("delay", [0.0, 0.3])  # measured: mid-write, and just after
def test_a_save_killed_mid_write_never_leaves_a_checkpoint_that_fails_to_restore(tmp_path, delay):
  """A process SIGKILLed while orbax writes step 160 (at two points of the write): afterwards
  the directory lists 80, or 80 and a complete 160, and the newest listed one restores whole."""
  script = tmp_path / "save.py"
  script.write_text(KILLED_SAVE)
  run = lambda *a, **k: subprocess.Popen([sys.executable, str(script), str(tmp_path / "ckpt"), *a],
                                         cwd=ROOT, stdout=subprocess.PIPE, text=True,
                                         env={**os.environ, "JAX_PLATFORMS": "cpu"}, **k)
  assert run("first").wait(timeout=300) == 0
  proc = run("second")
  assert proc.stdout.readline().strip() == "saving"
  time.sleep(delay)
  proc.kill()
  proc.wait(timeout=60)

  @flax.struct.dataclass
  class Big:
    env_steps: jax.Array
    data: jax.Array

  with Checkpointer(tmp_path / "ckpt", {"probe": 1}) as ckpt:
    steps = ckpt.all_steps()
    assert steps in ([80], [80, 160]), steps
    restored, step = ckpt.restore_newest_readable(Big(jnp.int32(0), jnp.zeros((2**24,))),
                                                  warn=lambda line: None)
  # a 160 committed by orbax but killed before its manifest was written is set aside, not restored
  assert step in steps and int(restored.env_steps) == step
  np.testing.assert_array_equal(np.asarray(restored.data)[[0, -1]], [step / 80] * 2)


def test_restore_without_checkpoint_raises_a_clear_error(tmp_path):
  with Checkpointer(tmp_path, resolved_config(TINY, TrackingProbe())) as ckpt:
    with pytest.raises(ValueError, match="no checkpoint found"):
      ckpt.check()


def _corrupt(step_dir):
  for path in (step_dir / "state").rglob("*"):
    if path.is_file():
      path.write_bytes(b"\x28\xb5\x2f\xfd" + b"\x00" * max(16, path.stat().st_size))


def test_a_corrupt_newest_checkpoint_falls_back_to_the_newest_that_restores(trained, tmp_path):
  env, _, state0, state1, state2, _ = trained
  with Checkpointer(tmp_path, resolved_config(TINY, env)) as ckpt:
    ckpt.save(state1, wait=True)
    ckpt.save(state2, wait=True)
  _corrupt(tmp_path / "160")
  lines = []
  with Checkpointer(tmp_path, resolved_config(TINY, env)) as ckpt:
    restored, step = ckpt.restore_newest_readable(state0, warn=lines.append)
    assert step == 80 and int(restored.env_steps) == 80
    np.testing.assert_array_equal(restored.learner.actor_params["params"]["MLP_0"]["Dense_0"]["kernel"],
                                  state1.learner.actor_params["params"]["MLP_0"]["Dense_0"]["kernel"])
    assert len(lines) == 2 and "160 cannot be restored" in lines[0] and "trying an older one" in lines[0]
    aside = tmp_path.with_name(tmp_path.name + ".unreadable") / "160"
    assert f"moved the unreadable checkpoint 160 to {aside}" == lines[1] and (aside / "state").is_dir()
    # The resumed run reaches step 160 again: its save is written, not skipped as already there.
    assert ckpt.all_steps() == [80]
    ckpt.save(state2, wait=True)
  with Checkpointer(tmp_path, resolved_config(TINY, env)) as ckpt:
    restored, step = ckpt.restore_newest_readable(state0, warn=lines.append)
  assert step == 160 and len(lines) == 2
  np.testing.assert_array_equal(restored.learner.actor_params["params"]["MLP_0"]["Dense_0"]["kernel"],
                                state2.learner.actor_params["params"]["MLP_0"]["Dense_0"]["kernel"])


def test_resume_is_refused_clearly_when_no_checkpoint_restores(trained, tmp_path):
  env, _, state0, state1, _, _ = trained
  with Checkpointer(tmp_path, resolved_config(TINY, env)) as ckpt:
    ckpt.save(state1, wait=True)
  _corrupt(tmp_path / "80")
  with Checkpointer(tmp_path, resolved_config(TINY, env)) as ckpt:
    with pytest.raises(CheckpointError, match=r"no checkpoint in .* can be restored: 80 \("):
      ckpt.restore_newest_readable(state0, warn=lambda line: None)

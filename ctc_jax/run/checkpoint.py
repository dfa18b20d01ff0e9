"""Orbax checkpoints of the whole ``TrainState`` with the resolved config stored beside it.

One checkpoint step = the env-step counter of the state. Each step directory holds two items,
written together by orbax's ``CheckpointManager`` (to a temporary directory that is renamed only
once complete, so an interrupted save never touches an earlier checkpoint):

- ``state``: the ``TrainState`` pytree through orbax's standard handler (parameters, optimiser
  states, replay buffer, normaliser, PRNG keys, counters, the batched env state), restored
  against an abstract target of the same structure;
- ``config``: the resolved configuration as JSON (env name, ``EnvConfig``, ``TrainConfig``).

Once a save has committed, a manifest of its files' sizes and SHA-256 digests is written beside
them (``MANIFEST``); a restore first checks it, so a checkpoint with a flipped byte, a missing
file or no manifest (a save cut short) is not restored but set aside like a torn one. A save that
fails (a full disk, an unwritable directory) is recorded at once (``failure``) and raised as a
``SaveError`` at the next call, naming the last good checkpoint.

``restore`` refuses a checkpoint whose stored config differs from the current one in anything
but ``RESUMABLE_FIELDS``, naming every differing field old -> new, and a checkpoint of another
``FORMAT``. Because all randomness lives in the state, a restored state runs the next chunk bit-for-bit like
the uninterrupted run.
"""

from __future__ import annotations

import pathlib
import sys
import threading
from typing import Any, Optional

import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp

# the run's description and the manifest, where callers find them with the checkpoints
from ctc_jax.run.compat import (FORMAT, MISSING, RESUMABLE_FIELDS, CheckpointError, check_compatible,  # noqa: F401
                                incompatibilities, json_roundtrip, resolved_config)
from ctc_jax.run.manifest import MANIFEST, manifest_problem, write_manifest  # noqa: F401

class _Corrupt(Exception):
  """A checkpoint whose files do not match its manifest (the message says how)."""


_STATE, _CONFIG = "state", "config"


class SaveError(CheckpointError):
  """A checkpoint could not be written; the message names the cause and the last good checkpoint."""


def _reason(e: BaseException) -> str:
  """``Type: first line of the message`` of an exception, at most 200 characters (the type alone
  where the message is only an object's repr, as some of tensorstore's are)."""
  text = str(e).strip()
  line = text.splitlines()[0] if text else ""
  if line.startswith("<") and ("bound method" in line or " object at 0x" in line):
    line = ""
  return (f"{type(e).__name__}: {line}" if line else type(e).__name__)[:200]


def _path_name(path) -> str:
  parts = []
  for entry in path:
    for attr in ("name", "key", "idx"):
      if hasattr(entry, attr):
        parts.append(str(getattr(entry, attr)))
        break
    else:
      parts.append(str(entry))
  return ".".join(parts)


def _leaf_names(tree) -> list[str]:
  return [_path_name(path) for path, _ in jax.tree_util.tree_flatten_with_path(tree)[0]]


def _storable(tree):
  """``tree`` with its zero-size leaves (e.g. ``mjx.Data.act`` of a model without actuator state)
  as None: they carry no data and orbax cannot write them; restore rebuilds them from the target."""
  return jax.tree.map(lambda leaf: None if np.prod(np.shape(leaf)) == 0 else leaf, tree)


def _layout(tree) -> dict[str, list]:
  return {name: [list(np.shape(leaf)), str(np.dtype(leaf.dtype))]
          for name, leaf in zip(_leaf_names(tree), jax.tree.leaves(tree))}


def _check_layout(stored: dict[str, list], current: dict[str, list], where) -> None:
  """Same config but another train-state layout means the code changed under the checkpoint."""
  diffs = [f"{name}: {stored.get(name, MISSING)} -> {current.get(name, MISSING)}"
           for name in sorted(set(stored) | set(current))
           if stored.get(name, MISSING) != current.get(name, MISSING)]
  if diffs:
    shown = "; ".join(diffs[:6]) + (f"; ... ({len(diffs) - 6} more)" if len(diffs) > 6 else "")
    raise CheckpointError(f"checkpoint {where} holds a train state of another layout (written by other "
                     f"code?), leaf [shape, dtype] old -> new: {shown}")


def _empty_like(target: Any) -> jax.Array:
  empty = jnp.zeros(np.shape(target), target.dtype)
  if isinstance(target, jax.Array) and target.committed:
    return jax.device_put(empty, target.sharding)
  return empty


def _committed_like(restored: jax.Array, target: Any) -> jax.Array:
  """Orbax hands back arrays committed to their device; jit outputs on one device are not, and
  jit keys its cache on that, so an uncommitted target gets an uncommitted copy (no retrace)."""
  if isinstance(target, jax.Array) and not target.committed:
    return jnp.asarray(np.asarray(restored))
  return restored


class Checkpointer:
  """Latest-``keep`` checkpoints of a run under ``directory`` (step = ``state.env_steps``).

  Saves are asynchronous (the next chunk runs while the previous state is written); ``close``
  or ``wait`` blocks until every started save is on disk.
  """

  def __init__(self, directory: str | pathlib.Path, config: dict[str, Any], keep: int = 3):
    if keep < 1:
      raise ValueError(f"keep must be >= 1, got {keep}")
    self.directory = pathlib.Path(directory).absolute()
    self.config = json_roundtrip(config)
    options = ocp.CheckpointManagerOptions(
        preservation_policy=ocp.checkpoint_managers.LatestN(keep), create=True,
        cleanup_tmp_directories=True)
    self.manager = ocp.CheckpointManager(self.directory, item_names=(_STATE, _CONFIG),
                                         options=options)
    self.failure: Optional[str] = None  # why a save failed (SaveError's message), once one has
    self._watcher: Optional[threading.Thread] = None  # waits for the save in flight, writes its manifest

  def latest_step(self) -> Optional[int]:
    return self.manager.latest_step()

  def all_steps(self) -> list[int]:
    return list(self.manager.all_steps())

  def save(self, state, wait: bool = False) -> int:
    """Starts saving ``state`` (a no-op if its step is already saved); returns the step. Raises
    ``SaveError`` if this save or an earlier one failed."""
    step = int(np.asarray(jax.device_get(state.env_steps)).reshape(-1)[0])  # shared by every seed
    self._join()
    if step not in self.manager.all_steps():
      try:
        self.manager.save(step, args=ocp.args.Composite(
            state=ocp.args.StandardSave(_storable(state)),
            config=ocp.args.JsonSave({"config": self.config, "layout": _layout(state)})), force=True)
      except Exception as e:  # noqa: BLE001 - orbax and the file system raise many types
        self._fail(step, e)
      self._join()
      self._watcher = threading.Thread(target=self._commit, args=(step,), daemon=True)
      self._watcher.start()
    if wait:
      self.wait()
    return step

  def _commit(self, step: int) -> None:
    """The watcher: waits for the save of ``step`` to commit, then writes its manifest."""
    try:
      self.manager.wait_until_finished()
      write_manifest(self.directory / str(step))
    except Exception as e:  # noqa: BLE001 - recorded; raised on the main thread
      self.failure = self.failure or self._message(step, e)

  def _message(self, step: int, e: BaseException) -> str:
    good = [s for s in self.all_steps() if s != step and (self.directory / str(s) / MANIFEST).is_file()]
    last = f"the last good checkpoint is {max(good)} in {self.directory}" if good else \
        f"no good checkpoint in {self.directory}"
    return f"saving checkpoint {step} failed ({_reason(e)}); {last}"

  def _fail(self, step: int, e: BaseException) -> None:
    self.failure = self.failure or self._message(step, e)
    raise SaveError(self.failure) from None

  def _join(self) -> None:
    """Waits for the watcher of the save in flight; raises ``SaveError`` if a save failed."""
    if self._watcher is not None:
      self._watcher.join()
      self._watcher = None
    if self.failure is not None:
      raise SaveError(self.failure)

  def wait(self) -> None:
    """Blocks until every started save has committed and has its manifest; ``SaveError`` if one failed."""
    self._join()
    self.manager.wait_until_finished()

  def _stored(self, step: Optional[int]) -> dict[str, Any]:
    step = self._step(step)
    return self.manager.restore(step, args=ocp.args.Composite(config=ocp.args.JsonRestore()))[_CONFIG]

  def stored_config(self, step: Optional[int] = None) -> dict[str, Any]:
    """The resolved config checkpoint ``step`` (default: latest) was written with."""
    return self._stored(step)["config"]

  def check(self, step: Optional[int] = None) -> int:
    """Raises ValueError unless checkpoint ``step`` (default: latest) can resume this config."""
    step = self._step(step)
    check_compatible(self.stored_config(step), self.config,
                     where=f"checkpoint {self.directory / str(step)}")
    return step

  def restore(self, target, step: Optional[int] = None):
    """The state of checkpoint ``step`` (default: latest), laid out like ``target``.

    ``target`` is a ``TrainState`` of arrays or of ``jax.ShapeDtypeStruct`` (with shardings,
    e.g. the state ``init`` returns): its structure, shapes, dtypes and placement are used.
    """
    step = self.check(step)
    _check_layout(self._stored(step)["layout"], _layout(target), self.directory / str(step))
    abstract = jax.tree.map(ocp.utils.to_shape_dtype_struct, _storable(target))
    restored = self.manager.restore(step, args=ocp.args.Composite(
        state=ocp.args.StandardRestore(abstract)))[_STATE]
    return jax.tree.map(lambda leaf, got: _empty_like(leaf) if got is None else _committed_like(got, leaf),
                        target, restored)

  def restore_newest_readable(self, target, warn=None):
    """(state, step) of the newest checkpoint that restores. A newer one that cannot be read
    (torn or corrupt files) is skipped with one line to ``warn``; a config or layout refusal is
    raised at once (every checkpoint of a run shares them). CheckpointError if none restores.

    Once an older one restores, the unreadable newer ones are moved aside (``set_aside``): left in
    place, the resumed run would reach their step again, find it saved, skip the save, and the
    next resume would fall back past everything trained since."""
    warn = warn or (lambda line: print(line, file=sys.stderr, flush=True))
    steps = sorted(self.manager.all_steps(), reverse=True)
    if not steps:
      raise CheckpointError(f"no checkpoint found in {self.directory}")
    failures, unreadable = [], []
    for step in steps:
      try:
        problem = manifest_problem(self.directory / str(step))
        if problem is not None:
          raise _Corrupt(problem)
        restored = self.restore(target, step)
      except CheckpointError:
        raise
      except Exception as e:  # noqa: BLE001 - orbax/tensorstore raise many types for bad data
        reason = str(e) if isinstance(e, _Corrupt) else _reason(e)
        failures.append(f"{step} ({reason})")
        unreadable.append(step)
        warn(f"checkpoint {self.directory / str(step)} cannot be restored ({reason}); "
             f"trying an older one" if step != steps[-1] else
             f"checkpoint {self.directory / str(step)} cannot be restored ({reason})")
        continue
      for bad in unreadable:
        warn(f"moved the unreadable checkpoint {bad} to {self.set_aside(bad)}")
      return restored, step
    raise CheckpointError(f"no checkpoint in {self.directory} can be restored: " + "; ".join(failures))

  def set_aside(self, step: int) -> pathlib.Path:
    """Moves checkpoint ``step`` out of the run's checkpoints, to ``<directory>.unreadable/``
    (kept, not deleted), so that step can be saved again; returns where it went."""
    aside = self.directory.with_name(self.directory.name + ".unreadable")
    aside.mkdir(exist_ok=True)
    dest, n = aside / str(step), 1
    while dest.exists():
      dest, n = aside / f"{step}.{n}", n + 1
    (self.directory / str(step)).rename(dest)
    self.manager.reload()
    return dest

  def _step(self, step: Optional[int]) -> int:
    step = self.latest_step() if step is None else step
    if step is None:
      raise CheckpointError(f"no checkpoint found in {self.directory}")
    if step not in self.manager.all_steps():
      raise CheckpointError(f"no checkpoint for step {step} in {self.directory}; "
                       f"have {sorted(self.manager.all_steps())}")
    return step

  def close(self) -> None:
    """Waits for pending saves and releases the manager (a failed save was already raised, or
    is in ``failure``)."""
    if self._watcher is not None:
      self._watcher.join()
      self._watcher = None
    try:
      self.manager.close()
    except Exception as e:  # noqa: BLE001 - a failed save: recorded, not raised over the run's own end
      self.failure = self.failure or f"closing the checkpoints failed ({_reason(e)})"

  def __enter__(self) -> "Checkpointer":
    return self

  def __exit__(self, *exc) -> None:
    self.close()

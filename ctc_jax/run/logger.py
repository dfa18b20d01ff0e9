"""Run logging: ``metrics.jsonl`` (one JSON object per line), TensorBoard scalars, ``config.json``.

Every line of ``metrics.jsonl`` is flushed when written, so a killed run loses nothing it logged.
A record is ``{"kind": "train" | "eval" | "event", "env_steps": ..., "time": ..., <metrics>}``;
non-finite numbers are written as ``null`` (strict JSON). A run of several seeds writes one record
per seed, each with its ``"seed"``. A resumed run appends to the same file.
When a run resumes from a checkpoint older than its last logged chunk, the chunks after it are
logged again; since resumption is bit-for-bit those lines repeat the earlier ones, and readers
(``read_metrics``) keep the last line per (kind, env_steps, seed).
"""

from __future__ import annotations

import json
import math
import pathlib
import time
from typing import Any, Iterable, Mapping, Optional

import numpy as np

METRICS_FILE = "metrics.jsonl"
CONFIG_FILE = "config.json"
TENSORBOARD_DIR = "tensorboard"


def _scalar(value: Any) -> Any:
  """A JSON-able Python scalar (None for NaN/inf) from a number, numpy or jax scalar."""
  if isinstance(value, (str, bool, dict)) or value is None:  # a dict: an event's summary, as it is
    return value
  value = np.asarray(value)
  if value.size != 1:
    raise ValueError(f"metrics must be scalars, got shape {value.shape}")
  value = value.item()
  if isinstance(value, float) and not math.isfinite(value):
    return None
  return value


def write_atomic(path: pathlib.Path, data: bytes | str) -> None:
  """Writes ``data`` to ``path`` atomically (temporary file, then rename): a reader or a kill
  mid-write sees the old file or the new one, never a torn one."""
  tmp = path.with_name(path.name + ".tmp")
  tmp.write_bytes(data.encode() if isinstance(data, str) else data)
  tmp.replace(path)


def write_json(path: pathlib.Path, tree: Mapping[str, Any]) -> None:
  """Writes ``tree`` to ``path`` atomically (``write_atomic``)."""
  write_atomic(path, json.dumps(tree, indent=2, sort_keys=False, default=str) + "\n")


class RunLogger:
  """Writes one run directory's metrics; ``resume_step`` appends to an existing run."""

  def __init__(self, run_dir: str | pathlib.Path, config: Mapping[str, Any],
               resume_step: Optional[int] = None, tensorboard: bool = True):
    self.run_dir = pathlib.Path(run_dir)
    self.run_dir.mkdir(parents=True, exist_ok=True)
    write_json(self.run_dir / CONFIG_FILE, config)
    path = self.run_dir / METRICS_FILE
    self._fix_torn_last_line(path)
    self._file = open(path, "a", encoding="utf-8")
    self._tb = None
    if tensorboard:
      from tensorboardX import SummaryWriter
      # purge_step hides events a crashed run logged past the checkpoint it resumes from.
      self._tb = SummaryWriter(str(self.run_dir / TENSORBOARD_DIR), purge_step=resume_step)
    if resume_step is not None:
      self.log("event", resume_step, {"event": "resume"})

  @staticmethod
  def _fix_torn_last_line(path: pathlib.Path) -> None:
    # A run killed mid-write can leave a partial last line; start appends on a fresh line.
    if path.exists() and path.stat().st_size:
      with open(path, "rb+") as f:
        f.seek(-1, 2)
        if f.read(1) != b"\n":
          f.write(b"\n")

  def log(self, kind: str, env_steps: int, metrics: Mapping[str, Any]) -> dict[str, Any]:
    """Appends one record (flushed) and its numeric entries as TensorBoard scalars ``kind/name``."""
    record = {"kind": kind, "env_steps": int(env_steps), "time": time.time()}
    record.update({name: _scalar(value) for name, value in metrics.items()})
    self._file.write(json.dumps(record) + "\n")
    self._file.flush()
    if self._tb is not None and kind != "event":
      suffix = f"/seed{record['seed']}" if "seed" in record else ""
      for name, value in record.items():
        if name not in ("kind", "env_steps", "time", "seed") and isinstance(value, (int, float)) \
            and not isinstance(value, bool):
          self._tb.add_scalar(f"{kind}/{name}{suffix}", value, int(env_steps))
      self._tb.flush()
    return record

  def log_seeds(self, kind: str, env_steps: int, metrics: Mapping[str, Any], seeds: list[int]) -> dict[str, Any]:
    """One record per seed, each with its ``seed`` (a metric with a leading seed axis gives each
    seed its own value, a scalar is shared); returns their mean over the seeds with a number
    (other entries: the first seed's)."""
    per_seed = lambda v, i: np.asarray(v)[i] if np.ndim(v) else v
    records = [self.log(kind, env_steps, {"seed": seed, **{k: per_seed(v, i) for k, v in metrics.items()}})
               for i, seed in enumerate(seeds)]
    def mean(k):
      values = [r[k] for r in records if isinstance(r[k], (int, float)) and not isinstance(r[k], bool)]
      return float(np.mean(values)) if values and k not in ("env_steps", "time", "seed") else records[0][k]
    return {k: mean(k) for k in records[0]}

  def log_error(self, error: BaseException) -> None:
    """Records why the run stopped; never raises (it must not mask ``error``)."""
    try:
      self.log("event", -1, {"event": "error", "error": f"{type(error).__name__}: {error}"})
    except Exception:  # noqa: BLE001
      pass

  def close(self) -> None:
    if not self._file.closed:
      self._file.close()
    if self._tb is not None:
      self._tb.close()
      self._tb = None

  def __enter__(self) -> "RunLogger":
    return self

  def __exit__(self, *exc) -> None:
    self.close()


def read_metrics(run_dir: str | pathlib.Path, kinds: Iterable[str] = ("train", "eval")
                 ) -> dict[str, list[dict[str, Any]]]:
  """The records of ``metrics.jsonl`` per kind, sorted by (env_steps, seed), the last line per
  (env_steps, seed) kept (unparseable lines, e.g. one torn by a kill, are skipped)."""
  kinds = tuple(kinds)
  latest: dict[str, dict[tuple, dict[str, Any]]] = {kind: {} for kind in kinds}
  with open(pathlib.Path(run_dir) / METRICS_FILE, encoding="utf-8") as f:
    for line in f:
      try:
        record = json.loads(line)
      except json.JSONDecodeError:
        continue
      if record.get("kind") in latest:
        latest[record["kind"]][(int(record["env_steps"]), record.get("seed") or 0)] = record
  return {kind: [by_step[s] for s in sorted(by_step)] for kind, by_step in latest.items()}


def time_to_returns(evals: list[tuple[int, float, Any]], thresholds: Iterable[float]) -> dict[str, list]:
  """``{threshold: [env_steps, seconds]}`` of the first evaluation at which every seed's return
  reached each threshold that was reached; ``evals``: ``(env_steps, process_seconds, returns of the
  seeds)`` in the order they were taken."""
  reached = {}
  for threshold in thresholds:
    hit = next(((steps, seconds) for steps, seconds, returns in evals
                if np.all(np.asarray(returns) >= threshold)), None)
    if hit is not None:
      reached[f"{threshold:g}"] = [int(hit[0]), round(float(hit[1]), 1)]
  return reached

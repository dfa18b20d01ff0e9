"""A checkpoint's manifest: its files' sizes and SHA-256 digests, written once its save has
committed and checked before it is restored (``manifest_problem``)."""

from __future__ import annotations

import hashlib
import json
import pathlib
from typing import Optional

from ctc_jax.run.logger import write_atomic


MANIFEST = "manifest.json"
"""In each step directory: ``{relative path: [size in bytes, SHA-256 hex digest]}`` of its other files."""


def _digest(path: pathlib.Path) -> str:
  sha = hashlib.sha256()
  with open(path, "rb") as f:
    for block in iter(lambda: f.read(1 << 20), b""):
      sha.update(block)
  return sha.hexdigest()


def _files(step_dir: pathlib.Path) -> list[pathlib.Path]:
  return sorted(p for p in step_dir.rglob("*") if p.is_file() and p.name != MANIFEST)


def write_manifest(step_dir: pathlib.Path) -> None:
  """Writes ``MANIFEST`` for the files of a committed checkpoint (atomically: all or nothing)."""
  entries = {str(p.relative_to(step_dir)): [p.stat().st_size, _digest(p)] for p in _files(step_dir)}
  write_atomic(step_dir / MANIFEST, json.dumps(entries, indent=0, sort_keys=True))


def manifest_problem(step_dir: pathlib.Path) -> Optional[str]:
  """None if the files of ``step_dir`` are those its manifest lists, else what differs (one phrase)."""
  try:
    entries = json.loads((step_dir / MANIFEST).read_text())
  except FileNotFoundError:
    return "no manifest: its save did not finish"
  except (OSError, ValueError) as e:
    return f"unreadable manifest ({type(e).__name__})"
  for name, (size, digest) in sorted(entries.items()):
    path = step_dir / name
    if not path.is_file():
      return f"{name} is missing"
    if path.stat().st_size != size or _digest(path) != digest:
      return f"{name} differs from its manifest"
  return None



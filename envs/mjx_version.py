"""The mujoco-mjx release our patches of MJX internals (``mjx_contact``, ``mjx_linesearch``,
``warp_contact``) were written against, and the check each runs before it patches."""

from __future__ import annotations

import importlib.metadata

SUPPORTED_MJX = "3.17."


def require_supported(what: str, advice: str) -> None:
  """Raises RuntimeError ("<what>; found mujoco-mjx <version>. <advice>") unless the installed
  mujoco-mjx is a ``SUPPORTED_MJX`` release."""
  version = importlib.metadata.version("mujoco-mjx")
  if not version.startswith(SUPPORTED_MJX):
    raise RuntimeError(f"{what}; found mujoco-mjx {version}. {advice}")

"""Named physics profiles: which MuJoCo solver options an environment runs with.

``exact`` keeps every option of Gymnasium's MJCF (that is what the parity tests need).
Other profiles change options on the ``MjModel`` before it is put on the device; each states
what it changes and why.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import mujoco


@dataclasses.dataclass(frozen=True)
class PhysicsProfile:
  name: str
  why: str
  options: dict[str, Any] = dataclasses.field(default_factory=dict)
  """Attributes of ``MjModel.opt`` to set (e.g. ``{"iterations": 4}``)."""

  def apply(self, mj_model: mujoco.MjModel) -> None:
    for key, value in self.options.items():
      setattr(mj_model.opt, key, value)


EXACT = PhysicsProfile(
    name="exact",
    why="Gymnasium's MJCF options unchanged (RK4, Newton, 100 iterations, tolerance 1e-8): "
        "parity with Gymnasium's own environments.")

PROFILES: dict[str, dict[str, PhysicsProfile]] = {
    "hopper": {"exact": EXACT},
    "walker2d": {"exact": EXACT},
    "ant": {"exact": EXACT},
}


def get(env_name: str, profile: str) -> PhysicsProfile:
  known = PROFILES.get(env_name, {"exact": EXACT})
  if profile not in known:
    raise ValueError(f"unknown physics profile {profile!r} for {env_name}; "
                     f"known: {', '.join(sorted(known))}")
  return known[profile]

"""Named physics profiles: which MuJoCo solver options and contact pairs an environment runs with.

``exact`` keeps every option of Gymnasium's MJCF (that is what the parity tests need).
Other profiles change the ``MjModel`` before it is put on the device (``MujocoTask`` calls
``apply``; MJX fixes its solver loop bounds and its collision pairs at that point); each states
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
  contacts: dict[str, tuple[int, int]] = dataclasses.field(default_factory=dict)
  """``(contype, conaffinity)`` to set per geom name; ``(0, 0)`` takes a geom out of every contact.

  MuJoCo collides two geoms when ``contype`` of either shares a bit with ``conaffinity`` of the
  other. Only pairs that cannot touch while the task is healthy may be dropped: MJX fixes its
  collision pairs when the model is put on the device, so a dropped pair costs no collision or
  constraint work at all."""

  def apply(self, mj_model: mujoco.MjModel) -> None:
    for key, value in self.options.items():
      if not hasattr(mj_model.opt, key):
        raise ValueError(f"physics profile {self.name!r}: MjOption has no field {key!r}")
      setattr(mj_model.opt, key, value)
    for geom, (contype, conaffinity) in self.contacts.items():
      geom_id = mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_GEOM, geom)
      if geom_id < 0:
        raise ValueError(f"physics profile {self.name!r}: the model has no geom {geom!r}")
      mj_model.geom_contype[geom_id] = contype
      mj_model.geom_conaffinity[geom_id] = conaffinity


EXACT = PhysicsProfile(
    name="exact",
    why="Gymnasium's MJCF options unchanged (RK4, Newton, 100 iterations, tolerance 1e-8): "
        "parity with Gymnasium's own environments.")

# What every ``fast`` profile changes (each choice measured in experiments/results/physics_study.json):
#  * iterations: Newton's cap, the smallest of {4, 6, 8} whose one decision still matches
#    Gymnasium on 1024 states as well as ``exact`` does (2 and 3 leave the solve unconverged at
#    some contact onsets; Walker2d and Ant need 6). In a vmapped batch the loop runs until the
#    slowest element exits (at 256 envs: Hopper 2.6 iterations on average, Ant 5.0, which reaches
#    its cap in 21 % of the batched solves; experiments/results/solver_iterations_cpu_fast.json);
#  * ls_iterations 2 (Gymnasium: 50): one line search refinement; 1 fails on Walker2d;
#  * tolerance 1e-5 (Gymnasium: 1e-8): float32 round-off of the solver's scaled gradient is ~1e-7,
#    so a gradient of 1e-8 is never reached and a converged step ends only once an iteration no
#    longer lowers the cost (experiments/results/solver_iterations_cpu.json: with ``exact``, after
#    at most 8 iterations, never the cap of 100); 1e-5 lets converged steps stop on the gradient;
#  * RK4 stays: Euler and implicitfast change the trajectory at once (one-decision observation
#    errors of 1e-1, three orders above the tolerance).
_FAST_SOLVER = "RK4 kept; Newton capped at {it} iterations, 2 line-search iterations, tolerance 1e-5"

FAST = {
    "hopper": PhysicsProfile(
        name="fast",
        why=_FAST_SOLVER.format(it=4) + " (float32 can't reach 1e-8); the torso-floor pair "
            "dropped: while healthy (z > 0.7, |angle| < 0.2) the torso's lowest point is at least "
            "0.45 m above the floor. The body-body pairs stay: the leg can fold onto the torso "
            "within the joint limits.",
        options={"iterations": 4, "ls_iterations": 2, "tolerance": 1e-5},
        # Floor (1, 1). Bit 2 joins the torso to the other body geoms but not to the floor.
        contacts={"torso_geom": (2, 2), "thigh_geom": (3, 3), "leg_geom": (3, 3),
                  "foot_geom": (3, 3)}),
    "walker2d": PhysicsProfile(
        name="fast",
        why=_FAST_SOLVER.format(it=6) + " (float32 can't reach 1e-8; 4 iterations miss parity at "
            "some contact onsets); the torso-floor and both thigh-floor pairs dropped: while "
            "healthy (z > 0.8, |angle| < 1) the torso is at least 0.64 m and the thighs at least "
            "0.1 m above the floor (Walker2d has no body-body pairs).",
        options={"iterations": 6, "ls_iterations": 2, "tolerance": 1e-5},
        contacts={"torso_geom": (0, 0), "thigh_geom": (0, 0), "thigh_left_geom": (0, 0)}),
    "ant": PhysicsProfile(
        name="fast",
        why=_FAST_SOLVER.format(it=6) + " (float32 can't reach 1e-8; 4 iterations miss parity); "
            "every floor pair stays: an Ant may flip over and is healthy for torso heights down "
            "to 0.2 m, below the torso sphere's radius, so any geom can touch the floor.",
        options={"iterations": 6, "ls_iterations": 2, "tolerance": 1e-5}),
}

PROFILES: dict[str, dict[str, PhysicsProfile]] = {
    name: {"exact": EXACT, "fast": FAST[name]} for name in ("hopper", "walker2d", "ant")
}


# What ``auto`` (train.py's default) runs on an accelerator, per env: ``fast`` where policies trained
# with it score within 10 % of their ``fast`` return in Gymnasium's own env and in MJX ``exact``
# (experiments/paper/policy_transfer.py, pooled over the three paper-scale seeds, Welch's 95 %
# interval; docs/physics.md), else ``exact``. On a CPU ``auto`` is
# always ``exact``: there the speed-up is smaller and runs compare with Gymnasium's own CPU env.
AUTO_ON_ACCELERATOR: dict[str, str] = {"hopper": "fast", "walker2d": "fast", "ant": "exact"}


def resolve(env_name: str, profile: str, platform: str) -> str:
  """The profile to run: ``profile`` itself, or for ``auto`` the choice above on ``platform``
  (``jax.default_backend()``: cpu, gpu, tpu)."""
  if profile != "auto":
    return profile
  if platform == "cpu":
    return EXACT.name
  return AUTO_ON_ACCELERATOR.get(env_name, EXACT.name)


def get(env_name: str, profile: str) -> PhysicsProfile:
  known = PROFILES.get(env_name, {"exact": EXACT})
  if profile not in known:
    raise ValueError(f"unknown physics profile {profile!r} for {env_name}; "
                     f"known: {', '.join(sorted(known))}")
  return known[profile]

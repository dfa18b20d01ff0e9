"""The candidate physics profiles physics_study.py compares with ``exact``: named option sets
(integrator, solver iterations, line-search iterations, tolerance) and, per env, the contact pairs
that cannot touch while the task is healthy."""

from __future__ import annotations

import re

import mujoco

from envs.physics import PhysicsProfile

RK4, EULER, IMPLICITFAST = (int(mujoco.mjtIntegrator.mjINT_RK4), int(mujoco.mjtIntegrator.mjINT_EULER),
                            int(mujoco.mjtIntegrator.mjINT_IMPLICITFAST))
INTEGRATOR_NAMES = {RK4: "RK4", EULER: "Euler", IMPLICITFAST: "implicitfast"}


def _candidate(name, contacts=None, **options):
  return PhysicsProfile(name=name, why="study candidate", options=options, contacts=contacts or {})


# Contact pairs that cannot touch while the task is healthy (physics.py says why), as
# (contype, conaffinity) per geom; the floor keeps (1, 1).
FLOOR_PAIRS_OFF = {
    # torso-floor: the torso's lowest point is >= 0.45 m up while z > 0.7 and |angle| < 0.2.
    # Bit 2 keeps the torso's contacts with the leg and foot (possible at the joint limits).
    "hopper": {"torso_geom": (2, 2), "thigh_geom": (3, 3), "leg_geom": (3, 3),
               "foot_geom": (3, 3)},
    # torso-floor and thigh-floor: >= 0.64 m / >= 0.1 m up while z > 0.8 and |angle| < 1.
    "walker2d": {"torso_geom": (0, 0), "thigh_geom": (0, 0), "thigh_left_geom": (0, 0)},
    "ant": {},
}
# Hopper also without its body-body contacts (torso-leg, torso-foot, thigh-foot): never seen in
# random-policy episodes, but reachable at the joint limits.
NO_SELF = {"hopper": {"torso_geom": (0, 0), "thigh_geom": (1, 0), "leg_geom": (1, 0),
                      "foot_geom": (1, 0)}}


INTEGRATORS = {"rk4": RK4, "euler": EULER, "implicitfast": IMPLICITFAST}
_COMMON = ("tol1e-6", "rk4_i4_ls8", "rk4_i4_ls2_tol1e-5", "rk4_i6_ls2_tol1e-5", "rk4_i2_ls4",
           "euler_i4_ls8", "implicitfast_i4_ls8")
DEFAULT_CANDIDATES = {
    "hopper": _COMMON + ("rk4_i3_ls2_tol1e-5", "rk4_i4_ls1_tol1e-5", "rk4_i4_ls2_tol1e-5_floor",
                         "rk4_i4_ls2_tol1e-5_noself"),
    "walker2d": _COMMON + ("rk4_i5_ls2_tol1e-5", "rk4_i6_ls1_tol1e-5", "rk4_i6_ls2_tol1e-5_floor"),
    "ant": _COMMON + ("rk4_i5_ls2_tol1e-5", "rk4_i8_ls2_tol1e-5", "rk4_i6_ls1_tol1e-5"),
}


def candidate(env_name: str, name: str) -> PhysicsProfile | None:
  """A study candidate by name: ``tol1e-6`` (Gymnasium's options, tolerance 1e-6) or
  ``<integrator>_i<iterations>_ls<ls_iterations>[_tol<tolerance>][_floor|_noself]`` (tolerance
  1e-6 unless named; ``_floor``
  drops the floor pairs that cannot touch while healthy, ``_noself`` also Hopper's body-body
  pairs). None if the name means nothing for this env."""
  if name == "tol1e-6":
    return _candidate(name, tolerance=1e-6)
  m = re.fullmatch(r"(rk4|euler|implicitfast)_i(\d+)_ls(\d+)(?:_tol(\d+e-\d+))?(?:_(floor|noself))?",
                   name)
  if m is None:
    return None
  contacts = {None: {}, "floor": FLOOR_PAIRS_OFF[env_name], "noself": NO_SELF.get(env_name)}[m[5]]
  if m[5] and not contacts:
    return None
  return _candidate(name, contacts, integrator=INTEGRATORS[m[1]], iterations=int(m[2]),
                    ls_iterations=int(m[3]), tolerance=float(m[4] or 1e-6))

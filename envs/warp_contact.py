"""Plane–capsule contact frames as C MuJoCo builds them, for the MuJoCo Warp that mujoco-mjx 3.17
vendors (backend ``warp``): the counterpart of ``envs/mjx_contact.py`` for MJX's JAX code.

MuJoCo Warp's ``plane_capsule`` (``collision_primitive_core.py``) frames the two contacts as stock
MJX does: when the capsule axis projected onto the plane is shorter than 0.5 (the capsule within
30 degrees of the normal), it substitutes a fixed tangent, ``(0, 1, 0)`` or ``(0, 0, 1)``, for the
projection. C MuJoCo (``mjc_PlaneCapsule``, then ``mju_makeFrame``) keeps the projected axis at every
tilt down to ``mjMINVAL``. ``envs/mjx_contact.py`` explains why that changes the friction pyramid,
and why only Ant, whose capsule legs stand steeply on the floor, is affected. Measured without this
module (``tests/envs/test_backend.py``'s one-decision check, float32): Ant's qpos/qvel leave Gymnasium by
0.86 and its clipped contact forces by 2.0; with it, by 3e-6 and 3e-5, as with the JAX backend.

``use_c_mujoco_plane_capsule_frame()`` puts the ``plane_capsule`` below where Warp's collision
wrapper looks it up (``collision_primitive.plane_capsule``). Warp generates a kernel's code, and
hashes its module, from the functions it references when the module is first built, so call this
before the first Warp step of the process (``envs.backend.put`` does).
"""

from __future__ import annotations

import warp as wp
from mujoco.mjx.third_party.mujoco_warp._src import collision_primitive
from mujoco.mjx.third_party.mujoco_warp._src import collision_primitive_core as core
from mujoco.mjx.third_party.mujoco_warp._src.types import mat23f

from envs.mjx_version import SUPPORTED_MJX, require_supported

_STOCK = collision_primitive.plane_capsule
MJ_MINVAL = 1e-15  # mju_normalize3's threshold (mjMINVAL)


@wp.func
def plane_capsule(plane_normal: wp.vec3, plane_pos: wp.vec3, capsule_pos: wp.vec3,
                  capsule_axis: wp.vec3, capsule_radius: float, capsule_half_length: float):
  """Two contacts, one per end sphere, framed as in C: [n, axis projected on the plane, n x t1]."""
  n = wp.normalize(plane_normal)
  t = capsule_axis - n * wp.dot(n, capsule_axis)
  norm = wp.length(t)
  t1 = wp.vec3(1.0, 0.0, 0.0)  # mju_normalize3's fallback
  if norm >= MJ_MINVAL:
    t1 = t / norm
  t2 = wp.cross(n, t1)
  frame = wp.mat33(n[0], n[1], n[2], t1[0], t1[1], t1[2], t2[0], t2[1], t2[2])
  # Distances and positions exactly as Warp (and C) compute them, with the raw plane normal.
  segment = capsule_axis * capsule_half_length
  dist1, pos1 = core.plane_sphere(plane_normal, plane_pos, capsule_pos + segment, capsule_radius)
  dist2, pos2 = core.plane_sphere(plane_normal, plane_pos, capsule_pos - segment, capsule_radius)
  pos = mat23f(pos1[0], pos1[1], pos1[2], pos2[0], pos2[1], pos2[2])
  return wp.vec2(dist1, dist2), pos, frame


def use_c_mujoco_plane_capsule_frame(enable: bool = True) -> None:
  """Put the C-matching collider where Warp's wrapper calls it; ``enable=False`` restores stock.

  Idempotent. Raises RuntimeError if mujoco-mjx is not 3.17.x. Affects modules built afterwards."""
  require_supported(f"envs.warp_contact patches the MuJoCo Warp that mujoco-mjx {SUPPORTED_MJX}x vendors",
                    "Check whether its plane_capsule still differs from C MuJoCo's frame.")
  collision_primitive.plane_capsule = plane_capsule if enable else _STOCK


def is_installed() -> bool:
  return collision_primitive.plane_capsule is plane_capsule

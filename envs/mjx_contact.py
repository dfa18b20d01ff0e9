"""Plane–capsule contact frames as C MuJoCo builds them, for MJX 3.17 (``impl="jax"``).

Why this exists
---------------
Both C MuJoCo 3.17 and stock MJX 3.17 make two contacts for a capsule on a plane, one per end
sphere of the capsule's segment. Distances and positions agree. The contact *frame* does not,
and that frame holds the friction directions (the pyramid edges of a condim-3 contact).

* C MuJoCo (``mjc_PlaneCapsule`` in ``engine_collision_primitive.c``) stores the plane normal
  ``n`` as the frame's first row and the capsule axis ``a`` unchanged as its second row. Then
  ``mju_makeFrame`` (``engine_util_spatial.c``, called for every contact in
  ``engine_collision_driver.c``) finishes the frame. The second row is used as it is unless it is
  shorter than 0.5, which a unit axis never is. It becomes ``t1 = a - n (n.a)``, normalised by
  ``mju_normalize3``, which gives ``(1, 0, 0)`` only when ``|t1| < mjMINVAL = 1e-15``. The third
  row is ``t2 = n x t1``. So ``t1`` is the axis projected onto the plane at *every* tilt, down to
  1e-15 rad from the normal. An exactly vertical capsule gets ``t1 = (1, 0, 0)``.
* Stock MJX (``collision_primitive.plane_capsule``) swaps in a fixed vector whenever the
  projected axis is shorter than 0.5, that is, whenever the capsule is within 30 degrees of the
  normal. It uses ``(0, 1, 0)``, or ``(0, 0, 1)`` if ``|n_y| >= 0.5``. This is
  ``mju_makeFrame``'s fallback for a missing second row, applied to the projection.
  Near-vertical capsules therefore get friction directions rotated about the normal relative to
  C MuJoCo, sometimes flipped in sign. An exactly vertical capsule gets ``(0, 1, 0)`` instead of
  ``(1, 0, 0)``. That vector is not projected onto the plane either, so under a tilted plane
  the stock "tangents" are not even orthogonal to the normal. For most rotations the condim-3
  pyramid (edges ``n +- mu t1``, ``n +- mu t2``) changes, and so do the contact forces.
  Gymnasium's Ant (capsule legs on a plane, condim 3, pyramidal cone) leaves the C trajectory at
  the first foot contact with a steep lower leg.

Hopper and Walker2d are not affected in practice. Their capsules lie in the x-z plane, so C
gives ``t1 = +-x, t2 = +-y`` and stock MJX gives ``t1 = y, t2 = -x``. These are the same four
pyramid edges in another order: the frames differ, the dynamics agree to rounding.

C MuJoCo's quirk is kept on purpose: if the axis is (within 1e-15) parallel to a normal other
than +-z, its ``t1 = (1, 0, 0)`` is not orthogonal to the normal.

``use_c_mujoco_plane_capsule_frame()`` puts ``plane_capsule`` below into MJX's collision table
(``collision_driver._COLLISION_FUNC[(PLANE, CAPSULE)]``). That changes the frame and nothing
else. The table is read when ``mjx.forward``/``mjx.step`` is *traced*, so call this before the
first ``jax.jit`` trace. Functions traced earlier keep the collider they were traced with, and so
do jit wrappers of the same Python function, because JAX caches traces per function.
"""

from __future__ import annotations

import mujoco
from jax import numpy as jp
from mujoco.mjx._src import collision_driver, collision_primitive
from mujoco.mjx._src.types import GeomType

from envs.mjx_version import SUPPORTED_MJX, require_supported

# pylint: disable=protected-access  (this module exists to patch MJX internals)

_KEY = (GeomType.PLANE, GeomType.CAPSULE)
_STOCK = collision_driver._COLLISION_FUNC[_KEY]


@collision_primitive.collider(ncon=2)
def plane_capsule(plane: collision_primitive.GeomInfo, cap: collision_primitive.GeomInfo):
  """Two contacts, one per end sphere, framed as in C: [n, axis projected on the plane, n x t1]."""
  n, axis = plane.mat[:, 2], cap.mat[:, 2]
  # mju_makeFrame: normalise the normal (row 1), project the axis (row 2) off it and normalise it,
  # with mju_normalize3's fallback (1, 0, 0) below mjMINVAL. The where keeps gradients finite.
  nn = n * (1.0 / jp.sqrt(n @ n))
  t = axis - nn * (nn @ axis)
  sq = t @ t
  norm = jp.sqrt(jp.where(sq > 0, sq, 1.0))
  degenerate = (sq == 0) | (norm < mujoco.mjMINVAL)
  t = jp.where(degenerate, jp.array([1.0, 0.0, 0.0], dtype=t.dtype), t * (1.0 / norm))
  frame = jp.stack([nn, t, jp.cross(nn, t)])
  segment = axis * cap.size[1]
  # Distance and position exactly as stock MJX (and C) compute them, with the raw plane normal.
  ends = [collision_primitive._plane_sphere(n, plane.pos, cap.pos + s, cap.size[0])
          for s in (segment, -segment)]
  dist = jp.stack([e[0] for e in ends])
  pos = jp.stack([e[1] for e in ends])
  return dist, pos, jp.stack([frame, frame])


def use_c_mujoco_plane_capsule_frame(enable: bool = True) -> None:
  """Put the C-matching plane–capsule collider into MJX's table; ``enable=False`` restores stock.

  Idempotent. Raises RuntimeError if mujoco-mjx is not 3.17.x. Affects only traces made afterwards.
  """
  require_supported(
      f"envs.mjx_contact patches MJX internals (collision_driver._COLLISION_FUNC) as they are in "
      f"mujoco-mjx {SUPPORTED_MJX}x",
      "Check whether this MJX still differs from C MuJoCo's plane-capsule contact frame before "
      "updating the patch.")
  collision_driver._COLLISION_FUNC[_KEY] = plane_capsule if enable else _STOCK


def is_installed() -> bool:
  """Whether MJX currently uses this module's plane–capsule collider."""
  return collision_driver._COLLISION_FUNC[_KEY] is plane_capsule

"""Which MJX implementation steps the physics: MJX's own JAX code (``jax``, the default) or MuJoCo
Warp's kernels behind the same ``mjx.step`` (``warp``, optional: ``pip install -e ".[warp]"``).

Both take the same ``MjModel`` with the same solver options (the physics profile is applied before
the model is put on the device), and both give each ``vmap`` element its own ``opt.timestep``.
What differs is held here:

* ``cfrc_ext`` (Ant observes it). Gymnasium calls ``mj_rnePostConstraint`` after ``mj_step``; MJX's
  ``rne_postconstraint`` exists only for ``jax``. For ``warp`` the model's
  ``run_rne_postconstraint`` option makes every forward pass compute it, RK4's stages included, so
  after a step ``cfrc_ext`` is that of the last stage, as Gymnasium's call after ``mj_step`` gives.
* Merging two states (an auto-reset picks the fresh state where an episode ended). For ``jax``
  every field is picked. For ``warp`` only the fields a step reads are (``STEP_INPUTS``: the
  state, the controls, the solver warm start); the rest are outputs the next step recomputes
  (the same holds for ``jax``) and are taken from the stepped state, because a ``DataWarp`` built
  leaf by leaf inside ``vmap`` leaks tracers in MJX 3.17 (its scratch contact and constraint
  arrays are shared by all worlds).
* Plane–capsule contact frames: Warp's are stock MJX's. ``put`` installs C MuJoCo's
  (``envs/warp_contact.py``), as ``MujocoTask`` does for JAX (``envs/mjx_contact.py``).
* The contact list: ``jax`` keeps a per-world list; ``warp`` keeps one list for all worlds, so a
  per-element contact query (``MujocoTask.in_contact``) is offered for ``jax`` only.

``warp`` runs in float32 only (``EnvConfig.validate`` says so before anything is compiled).
"""

from __future__ import annotations

from typing import Any, Callable

import jax
import mujoco
from mujoco import mjx

# The mjx.Data fields mjx.step reads; every other field is an output it recomputes.
STEP_INPUTS = ("time", "qpos", "qvel", "act", "ctrl", "qacc_warmstart", "qfrc_applied",
               "xfrc_applied", "mocap_pos", "mocap_quat", "eq_active")


def put(mj_model: mujoco.MjModel, backend: str, needs_cfrc_ext: bool, max_worlds: int = 1):
  """(model, data0) of ``mj_model`` on the device, for ``backend``.

  ``warp`` sizes its buffers from MJX's JAX implementation, which allocates every contact and
  constraint row the model can produce: per world that many constraint rows, and that many
  contacts times ``max_worlds`` in the contact list all worlds share."""
  model = mjx.put_model(mj_model, impl=backend)
  if backend != "warp":
    return model, mjx.make_data(mj_model, impl=backend)
  from envs import warp_contact  # noqa: PLC0415  (imports warp-lang, which is optional)

  warp_contact.use_c_mujoco_plane_capsule_frame()  # before the first Warp module is built
  if needs_cfrc_ext:
    model = model.tree_replace({"opt._impl.run_rne_postconstraint": True})
  # MuJoCo Warp prints a line from the device for every world whose solver reaches its iteration
  # cap, every step: ``fast`` caps it by design (83 051 lines in one benchmark on an H200). Those
  # two are not overflows (``overflowed``); the real overflows still print, and are counted.
  model = model.tree_replace({"opt._impl.warn_overflow": _overflow_bits()})
  ncon, nefc = static_sizes(mj_model)
  data = mjx.make_data(mj_model, impl="warp", naconmax=max(1, ncon) * max_worlds, njmax=max(1, nefc))
  return model, data


def static_sizes(mj_model: mujoco.MjModel) -> tuple[int, int]:
  """(contacts, constraint rows) one world can have at most: what MJX's JAX implementation
  allocates for ``mj_model``."""
  data = mjx.make_data(mj_model, impl="jax")
  return int(data._impl.contact.dist.shape[0]), int(data._impl.efc_J.shape[0])


def clear_overflow(data: mjx.Data) -> mjx.Data:
  """``data`` with MuJoCo Warp's per-world overflow flags cleared (they are sticky until its own
  reset, which ours does not call); unchanged for ``jax``."""
  if data.impl != mjx.Impl.WARP:
    return data
  return data.tree_replace({"_impl.overflow": jax.numpy.zeros_like(data._impl.overflow)})


def overflowed(data: mjx.Data) -> jax.Array:
  """Whether a step since ``clear_overflow`` outgrew a buffer (``warp``: contacts, constraint rows,
  collision pairs; a batch larger than ``max_worlds`` does this). Solver iteration caps are not
  overflows (``fast`` reaches them by design). Always false for ``jax``, whose lists are static."""
  if data.impl != mjx.Impl.WARP:
    return jax.numpy.zeros((), bool)
  return (data._impl.overflow & _overflow_bits()) != 0


def _overflow_bits() -> int:
  """MuJoCo Warp's overflow flags (``OverflowType``) less the solver's iteration caps."""
  import mujoco.mjx.third_party.mujoco_warp as mjw  # noqa: PLC0415  (only with warp-lang)
  caps = mjw.OverflowType.ITERATIONS | mjw.OverflowType.LS_ITERATIONS
  return int(mjw.OverflowType.ALL & ~caps)


def post_constraint(model: mjx.Model, data: mjx.Data) -> mjx.Data:
  """``data`` with ``cfrc_ext`` current after a step (Gymnasium's ``mj_rnePostConstraint``)."""
  if data.impl == mjx.Impl.WARP:  # already computed by the step's forward passes (see ``put``)
    return data
  return mjx.rne_postconstraint(model, data)


def _is_data(x) -> bool:
  return isinstance(x, mjx.Data)


def map_states(pick: Callable[[jax.Array, jax.Array], jax.Array], a: Any, b: Any) -> Any:
  """``jax.tree.map(pick, a, b)`` over two states of the same structure, except that an
  ``mjx.Data`` of the ``warp`` backend maps only ``STEP_INPUTS`` and keeps ``b``'s other fields."""

  def node(x, y):
    if _is_data(x) and x.impl == mjx.Impl.WARP:
      return y.replace(**{k: pick(getattr(x, k), getattr(y, k)) for k in STEP_INPUTS})
    return jax.tree.map(pick, x, y)

  return jax.tree.map(node, a, b, is_leaf=_is_data)


def contacts(data: mjx.Data):
  """The per-world contact list of ``data`` (``jax`` only)."""
  if data.impl != mjx.Impl.JAX:
    raise NotImplementedError(
        f"per-element contact queries read MJX's per-world contact list, which backend "
        f"{data.impl.value!r} does not keep; build the environment with backend='jax'")
  # MJX 3.17 keeps the contact list among its implementation-specific fields.
  return data._impl.contact if hasattr(data._impl, "contact") else data.contact

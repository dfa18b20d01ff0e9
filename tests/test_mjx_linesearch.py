"""MJX's line search as a while loop (envs/mjx_linesearch.py): the same physics as MJX's own scan,
chosen per trace, resolved per platform, and refused when unknown."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

import envs
from envs import mjx_linesearch
from envs.base import gymnasium_asset


def _primitives(jaxpr) -> list[str]:
  """Every primitive's name in ``jaxpr`` and its sub-jaxprs (loop and cond bodies)."""
  names = []
  for eqn in jaxpr.eqns:
    names.append(eqn.primitive.name)
    for param in eqn.params.values():
      for sub in (param if isinstance(param, (list, tuple)) else [param]):
        inner = getattr(sub, "jaxpr", None)
        if inner is not None:
          names += _primitives(getattr(inner, "jaxpr", inner))
  return names


def test_the_while_loop_steps_the_same_physics_as_mjx_scan():
  """One vmapped mjx.step of Hopper (Gymnasium's options: 50 line-search iterations) from states
  in contact: equal to the last bit, while the traced step has no scan left in its line search."""
  mj_model = mujoco.MjModel.from_xml_path(gymnasium_asset("hopper.xml"))
  model, data0 = mjx.put_model(mj_model), mjx.make_data(mj_model)
  rng = np.random.default_rng(0)
  qpos = np.asarray(mj_model.qpos0) + rng.uniform(-0.1, 0.1, (4, mj_model.nq))
  qpos[:, 1] -= 0.15  # feet pressed into the floor: the solver has contacts to resolve
  batch = jax.vmap(lambda q: data0.replace(qpos=jnp.asarray(q, data0.qpos.dtype)))(qpos)

  def stepper(loop):
    def step(d):
      with mjx_linesearch.use(loop):
        return jax.vmap(lambda x: mjx.step(model, x))(d)
    return step

  scans = {loop: _primitives(jax.make_jaxpr(stepper(loop))(batch).jaxpr).count("scan")
           for loop in mjx_linesearch.LOOPS}
  assert scans["scan"] > scans["while"], scans
  got = {loop: jax.jit(stepper(loop))(batch) for loop in mjx_linesearch.LOOPS}
  assert float(jnp.abs(got["scan"]._impl.efc_force).max()) > 0  # the line search had work to do
  for field in ("qpos", "qvel", "qacc", "qacc_warmstart", "_impl.efc_force"):
    read = lambda d: np.asarray(functools.reduce(getattr, field.split("."), d))
    np.testing.assert_array_equal(read(got["while"]), read(got["scan"]), err_msg=field)


def test_auto_resolves_per_platform_and_unknown_loops_are_refused():
  assert mjx_linesearch.resolve("auto", "cpu") == "while"
  assert mjx_linesearch.resolve("auto", "gpu") == "scan"
  assert mjx_linesearch.resolve("scan", "cpu") == "scan"
  assert envs.make_config("hopper").linesearch == mjx_linesearch.resolve("auto", jax.default_backend())
  assert envs.make_config("hopper", linesearch="scan").linesearch == "scan"
  with pytest.raises(ValueError, match="unknown linesearch 'zoom'"):
    envs.make_config("hopper", linesearch="zoom")
  with pytest.raises(ValueError, match="unknown linesearch loop 'zoom'"):
    mjx_linesearch.resolve("zoom", "cpu")

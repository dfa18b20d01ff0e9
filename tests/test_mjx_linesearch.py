"""MJX's line search as a while loop (envs/mjx_linesearch.py): the same physics as MJX's own scan,
chosen per trace, resolved per platform, and refused when unknown."""

from __future__ import annotations

import functools
import pathlib
import sys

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


def _hopper_in_contact(batch: int = 4):
  """Hopper (Gymnasium's options: 50 line-search iterations) and a batch of states with the feet
  pressed into the floor, so the solver has contacts to resolve; and a vmapped mjx.step under a
  given line-search loop."""
  mj_model = mujoco.MjModel.from_xml_path(gymnasium_asset("hopper.xml"))
  model, data0 = mjx.put_model(mj_model), mjx.make_data(mj_model)
  rng = np.random.default_rng(0)
  qpos = np.asarray(mj_model.qpos0) + rng.uniform(-0.1, 0.1, (batch, mj_model.nq))
  qpos[:, 1] -= 0.15
  states = jax.vmap(lambda q: data0.replace(qpos=jnp.asarray(q, data0.qpos.dtype)))(qpos)

  def stepper(loop):
    def step(d):
      with mjx_linesearch.use(loop):
        return jax.vmap(lambda x: mjx.step(model, x))(d)
    return step
  return states, stepper


def test_the_while_loop_steps_the_same_physics_as_mjx_scan():
  """One vmapped mjx.step from states in contact: equal to the last bit under every loop, while
  the traced step has no scan left in its line search."""
  batch, stepper = _hopper_in_contact()

  scans = {loop: _primitives(jax.make_jaxpr(stepper(loop))(batch).jaxpr).count("scan")
           for loop in mjx_linesearch.LOOPS}
  assert scans["scan"] > scans["while"], scans
  got = {loop: jax.jit(stepper(loop))(batch) for loop in mjx_linesearch.LOOPS}
  assert float(jnp.abs(got["scan"]._impl.efc_force).max()) > 0  # the line search had work to do
  for loop in ("while", "while_active"):
    for field in ("qpos", "qvel", "qacc", "qacc_warmstart", "_impl.efc_force"):
      read = lambda d: np.asarray(functools.reduce(getattr, field.split("."), d))
      np.testing.assert_array_equal(read(got[loop]), read(got["scan"]), err_msg=f"{loop}: {field}")


def test_auto_resolves_per_platform_and_unknown_loops_are_refused():
  assert mjx_linesearch.resolve("auto", "cpu") == "while_active"
  assert mjx_linesearch.resolve("auto", "gpu") == "scan"
  assert mjx_linesearch.resolve("scan", "cpu") == "scan"
  assert envs.make_config("hopper").linesearch == mjx_linesearch.resolve("auto", jax.default_backend())
  assert envs.make_config("hopper", linesearch="scan").linesearch == "scan"
  with pytest.raises(ValueError, match="unknown linesearch 'zoom'"):
    envs.make_config("hopper", linesearch="zoom")
  with pytest.raises(ValueError, match="unknown linesearch loop 'zoom'"):
    mjx_linesearch.resolve("zoom", "cpu")


def test_while_active_skips_only_the_searches_of_finished_elements():
  """Counted with experiments/solver_iterations.py's host callbacks, one batched solve: under
  ``while_active`` the searches of elements whose Newton loop has finished run no iteration, and
  every other search runs as many as under ``while``. Under ``while`` some finished element did
  search, so there was something to skip."""
  sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "experiments"))
  import solver_iterations as si
  batch, stepper = _hopper_in_contact(batch=8)
  records = {}
  for loop in ("while", "while_active"):
    events = si.Events()
    with si.counting(events):
      jax.block_until_ready(jax.jit(stepper(loop))(batch))
      jax.effects_barrier()
    records[loop] = si.solves(events, batch=8)
  assert len(records["while"]) == len(records["while_active"]) >= 1
  finished_searched = 0
  for a, b in zip(records["while"], records["while_active"]):
    np.testing.assert_array_equal(a["newton"], b["newton"])
    np.testing.assert_array_equal(a["running"], b["running"])
    np.testing.assert_array_equal(np.where(a["running"], a["ls"], 0), b["ls"])
    finished_searched += int((a["ls"][~a["running"]] > 0).sum())
  assert finished_searched > 0

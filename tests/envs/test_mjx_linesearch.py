"""MJX's line search as a while loop (envs/mjx_linesearch.py): the same physics as MJX's own scan,
chosen per trace, resolved per platform, and refused when unknown; and the closed-form search,
which lowers the cost at least as far as MJX's with no loop."""

from __future__ import annotations

import contextlib
import functools

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx
from mujoco.mjx._src import solver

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
  assert mjx_linesearch.resolve("auto", "gpu") == "closed_form"
  # MJX's own search (policy_transfer.py's plain profile names) stays bitwise MJX's everywhere
  assert (mjx_linesearch.mjx_search("cpu"), mjx_linesearch.mjx_search("gpu")) == ("while_active", "scan")
  assert mjx_linesearch.resolve("scan", "cpu") == "scan"
  assert mjx_linesearch.resolve("closed_form", "gpu") == "closed_form"
  assert envs.make_config("hopper").linesearch == mjx_linesearch.resolve("auto", jax.default_backend())
  assert envs.make_config("hopper", linesearch="scan").linesearch == "scan"
  with pytest.raises(ValueError, match="unknown linesearch 'zoom'"):
    envs.make_config("hopper", linesearch="zoom")
  with pytest.raises(ValueError, match="unknown linesearch loop 'zoom'"):
    mjx_linesearch.resolve("zoom", "cpu")


@contextlib.contextmanager
def _counting(records: list):
  """While tracing inside, ordered host callbacks append ("newton", iterations) per Newton solve and
  ("ls", bodies run, whether its element's Newton loop was still running) per ``while`` line
  search; under ``vmap`` element by element. Same iterates as without."""
  mjx_linesearch.install()  # first, or installing while tracing would replace `search` below
  stock_while, stock_ls, stock_search = jax.lax.while_loop, mjx_linesearch._while_loop, solver._linesearch
  running = []  # the element's Newton condition, at the start of each Newton body (traced)

  def search(m, d, ctx):
    running.append(mjx_linesearch.solver_running(m, d, ctx))
    try:
      return stock_search(m, d, ctx)
    finally:
      running.pop()

  def newton_loop(cond, body, init):
    out = stock_while(cond, body, init)
    if isinstance(init, solver.Context):
      jax.debug.callback(lambda n: records.append(("newton", int(n))), out.solver_niter, ordered=True)
    return out

  def ls_loop(cond, body, init, max_iter):
    val, count = mjx_linesearch.counted_while_loop(cond, body, init, max_iter)
    jax.debug.callback(lambda n, r: records.append(("ls", int(n), bool(r))), count, running[-1],
                       ordered=True)
    return val

  jax.lax.while_loop, mjx_linesearch._while_loop, solver._linesearch = newton_loop, ls_loop, search
  try:
    yield
  finally:
    jax.lax.while_loop, mjx_linesearch._while_loop, solver._linesearch = stock_while, stock_ls, stock_search


def test_while_active_skips_only_the_searches_of_finished_elements():
  """Counted with host callbacks, one batched step: under ``while_active`` the searches of elements
  whose Newton loop has finished run no iteration, and every other search runs as many as under
  ``while``. Under ``while`` some finished element did search, so there was something to skip."""
  batch, stepper = _hopper_in_contact(batch=8)
  counts = {}
  for loop in ("while", "while_active"):
    records = []
    with _counting(records):
      jax.block_until_ready(jax.jit(stepper(loop))(batch))
      jax.effects_barrier()
    counts[loop] = ([r[1] for r in records if r[0] == "newton"],
                    np.array([r[1:] for r in records if r[0] == "ls"]).reshape(-1, 2))
  (newton, ls), (newton_active, ls_active) = counts["while"], counts["while_active"]
  assert newton and newton == newton_active and ls.shape == ls_active.shape
  running = ls[:, 1].astype(bool)
  np.testing.assert_array_equal(ls_active[:, 1], ls[:, 1])
  np.testing.assert_array_equal(ls_active[:, 0], np.where(running, ls[:, 0], 0))
  assert (ls[~running, 0] > 0).sum() > 0


def _first_newton_iterate(states, model):
  """The solver's context where its Newton loop starts (qacc_smooth, constraints of ``states``)."""
  d = mjx.forward(model, states)
  d = d.replace(qacc=d.qacc_smooth)
  return d, solver.Context.create(model, d)


def test_closed_form_lowers_the_cost_at_least_as_far_as_mjx_search_without_a_loop():
  """From the first Newton iterate of states in contact, the closed-form step lowers the solver's
  cost at least as far as MJX's zoom search does (to float32 round-off), and by far more than
  round-off; one vmapped step then stays within 1e-4 of scan's, and its trace has no line-search
  loop left (only the Newton loop)."""
  mj_model = mujoco.MjModel.from_xml_path(gymnasium_asset("hopper.xml"))
  model = mjx.put_model(mj_model)
  batch, stepper = _hopper_in_contact(batch=8)

  def cost_after(search):
    def one(d):
      d, ctx = _first_newton_iterate(d, model)
      return ctx.cost, solver._update_constraint(model, d, search(model, d, ctx)).cost
    return jax.jit(jax.vmap(one))(batch)

  start, zoom = cost_after(mjx_linesearch._STOCK_SEARCH)
  _, closed = cost_after(mjx_linesearch.closed_form)
  start, zoom, closed = map(np.asarray, (start, zoom, closed))
  assert (start - zoom > 1.0).all(), (start, zoom)  # the search had a long way to go
  np.testing.assert_array_less(closed, zoom + 1e-6 * np.abs(start) + 1e-3)

  count = lambda loop, name: _primitives(jax.make_jaxpr(stepper(loop))(batch).jaxpr).count(name)
  assert count("closed_form", "scan") == count("while", "scan") < count("scan", "scan")
  assert count("closed_form", "while") == count("scan", "while")  # the Newton loop alone
  got, ref = jax.jit(stepper("closed_form"))(batch), jax.jit(stepper("scan"))(batch)
  for field in ("qpos", "qvel", "qacc"):
    np.testing.assert_allclose(np.asarray(getattr(got, field)), np.asarray(getattr(ref, field)),
                               atol=1e-4, rtol=1e-4, err_msg=field)


_BALL = """<mujoco><option cone="{cone}"/><worldbody><geom type="plane" size="1 1 .1"/>
<body pos="0 0 .09"><joint type="slide" axis="1 0 0" frictionloss="{fl}"/>
<joint type="slide" axis="0 0 1"/><geom type="sphere" size=".1"/></body></worldbody></mujoco>"""


@pytest.mark.parametrize("cone, frictionloss, refusal", [("elliptic", 0, "elliptic"),
                                                          ("pyramidal", 0.1, "friction loss"),
                                                          ("pyramidal", 0, None)])
def test_closed_form_refuses_what_it_does_not_model(cone, frictionloss, refusal):
  """Elliptic cones and friction loss are refused when the step is traced; MJX's own search traces
  the same models, and a pyramidal frictionless one traces under closed_form too."""
  mj_model = mujoco.MjModel.from_xml_string(_BALL.format(cone=cone, fl=frictionloss))
  model, data = mjx.put_model(mj_model), mjx.make_data(mj_model)

  def trace(loop):
    with mjx_linesearch.use(loop):
      return jax.make_jaxpr(lambda d: mjx.step(model, d))(data)
  trace("scan")
  if refusal is None:
    trace("closed_form")
    return
  with pytest.raises(ValueError, match=refusal):
    trace("closed_form")

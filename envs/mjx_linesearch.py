"""MJX's line search as a loop that stops once it has converged, or in closed form with no loop, for
MJX 3.17 (``impl="jax"``).

Why this exists
---------------
Every iteration of MJX's Newton (and CG) constraint solver runs a zoom line search
(``solver._linesearch``). MJX writes that search with ``solver._while_loop_scan``: a ``lax.scan``
of ``ls_iterations`` steps whose step is a ``lax.cond`` that does nothing once the search's own
condition says it has converged. It is a scan so that reverse-mode autodiff goes through it.
Under ``vmap`` the cond becomes a select, so every step computes its body anyway: with Gymnasium's
options (the ``exact`` profile: 50 line-search iterations) each Newton iteration the batch runs
computes 50 line-search bodies, converged or not. (The Newton loop itself ends early: in float32
after at most 8 iterations of its cap of 100, experiments/results/solver_iterations_cpu.json.)

``while`` runs the same condition and body under ``lax.while_loop`` (with the scan's bound on the
count): the same iterates and the same result, but the loop ends once every element of the batch
has converged. The trainer never differentiates through the physics, so the scan's autodiff is not
needed. On the 2-core CPU the states after 24 decisions are bitwise equal for all three envs, and an
``exact`` decision takes 1.4× (Hopper, Walker2d) to 1.9× (Ant) less time (docs/physics.md,
"The line search's loop"). The batch waits for its slowest search, so the saving shrinks with the
batch: at 256 envs ``while`` runs 1.6× (Ant) to 2.2× (Walker2d) fewer line-search bodies than the
scan (experiments/results/solver_iterations_cpu.json). The ``fast`` profiles run 2 line-search
iterations, where this changes little.

``while_active`` also ends the search at once for elements whose Newton loop has finished. Under
``vmap`` the Newton loop runs its body for every element until all are done, and drops what the
finished ones compute; their searches, about half of all
(experiments/results/solver_iterations_cpu.json), only made the batch wait. Their condition is
``solver.solve``'s loop condition on the iterate the body starts from, which is patched in through
``solver._linesearch`` (``solver_running``). The results are again bitwise equal, and the batch
runs the searches that count: for Ant at 256 envs 133 line-search bodies per batched solve against
``while``'s 185.

``closed_form`` replaces the search itself: it finds the exact minimizer of the cost along the
search direction, without a loop. With pyramidal cones and no friction loss (Hopper, Walker2d and
Ant) that cost is a convex piecewise quadratic in the step size α: a constraint row enters or
leaves the active set where ``Jaref + α·J·search`` crosses zero. Its slope is evaluated at every
such crossing at once (an nefc × nefc comparison per element, one fused step on a GPU), the pair
of adjacent crossings where the slope changes sign brackets the minimizer, and on that segment the
cost is one quadratic, minimized in closed form. MJX's zoom search stops once the slope is below
its tolerance, so the two differ within that tolerance: the states are *not* bitwise equal to
``scan``'s (the parity tests against Gymnasium bound them). Under ``vmap`` no element waits for
another's search, which is what the loops above cannot avoid. Models with elliptic cones or friction
loss are refused.

Which loop a trace gets is chosen per trace (``use``), so envs built with either can live in one
process: ``install`` puts a dispatcher in place of ``_while_loop_scan`` that reads the choice when
MJX's solver is *traced*, and does what stock MJX does unless the caller asked for a while loop.
"""

from __future__ import annotations

import contextlib
import contextvars
from typing import Iterator

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco.mjx._src import math as mjx_math
from mujoco.mjx._src import solver, support
from mujoco.mjx._src.types import ConeType, DisableBit

from envs.mjx_version import SUPPORTED_MJX, require_supported

# pylint: disable=protected-access  (this module exists to patch MJX internals)

LOOPS = ("scan", "while", "while_active", "closed_form")
AUTO_ON = {"cpu": "while_active"}
"""What ``auto`` runs per platform (``jax.default_backend()``); on any other (a GPU, a TPU):
``AUTO_ON_ACCELERATOR``."""
AUTO_ON_ACCELERATOR = "closed_form"
"""``auto`` on a GPU or TPU since 2026-12-21 (MJX's own ``scan`` before; ``--linesearch scan``
keeps it). Chosen on a prediction, not yet on a GPU timing: the program XLA builds for an H100 has
about 12 times fewer kernels per ``exact`` decision under it than under ``scan`` and the same
host waits (experiments/results/gpu_kernels_h100.json; README, "MJX's line search"), and the GPU
step is launch-bound. Its fidelity checks pass on all three envs, as ``scan``'s do."""
MJX_SEARCH_ON = {"cpu": "while_active"}
"""The loop that gives MJX's own search's states (bitwise) fastest per platform; any other:
``scan`` (``mjx_search``)."""

_STOCK = solver._while_loop_scan
_STOCK_SEARCH = solver._linesearch
_LOOP = contextvars.ContextVar("mjx_linesearch_loop", default="scan")
_RUNNING = contextvars.ContextVar("mjx_linesearch_running", default=None)
"""While ``while_active`` traces a line search: its element's Newton condition (a traced bool)."""


def resolve(loop: str, platform: str) -> str:
  """``loop`` itself, or for ``auto`` the choice in ``AUTO_ON`` on ``platform``."""
  if loop == "auto":
    return AUTO_ON.get(platform, AUTO_ON_ACCELERATOR)
  if loop not in LOOPS:
    raise ValueError(f"unknown linesearch loop {loop!r}; expected auto or one of {', '.join(LOOPS)}")
  return loop


def mjx_search(platform: str) -> str:
  """The loop on ``platform`` whose states are MJX's own search's, bit for bit: what a script
  means by a profile's plain name (policy_transfer.py's ``exact``, against ``exact_closed_form``)."""
  return MJX_SEARCH_ON.get(platform, "scan")


def counted_while_loop(cond_fun, body_fun, init_val, max_iter):
  """``_while_loop_scan``'s semantics (at most ``max_iter`` bodies, none once ``cond_fun`` is false)
  as a loop that ends when the condition does: (the final value, the number of bodies run)."""

  def cond(carry):
    val, count = carry
    return (count < max_iter) & cond_fun(val)

  def body(carry):
    val, count = carry
    return body_fun(val), count + 1

  return jax.lax.while_loop(cond, body, (init_val, 0))


def _while_loop(cond_fun, body_fun, init_val, max_iter):
  return counted_while_loop(cond_fun, body_fun, init_val, max_iter)[0]


def solver_running(m, d, ctx) -> jax.Array:
  """``solver.solve``'s loop condition (a closure there, as of mujoco-mjx 3.17) on the Newton
  iterate ``ctx``: whether the element's solver would run another iteration."""
  improvement = solver._rescale(m, d, ctx.prev_cost - ctx.cost)
  gradient = solver._rescale(m, d, mjx_math.norm(ctx.grad))
  done = ctx.solver_niter >= m.opt.iterations
  done |= improvement < m.opt.tolerance
  done |= gradient < m.opt.tolerance
  return ~done


def closed_form(m, d, ctx):
  """The step to the exact minimizer of the solver's cost along ``ctx.search`` (pyramidal cones, no
  friction loss): the same quadratics as MJX's ``solver._linesearch``, minimized without a loop.
  Like MJX's search, the step is taken only if it lowers the cost."""
  if m.opt.cone != ConeType.PYRAMIDAL:
    raise ValueError("linesearch closed_form needs pyramidal friction cones; this model's are "
                     "elliptic (use scan, while or while_active)")
  if (np.any(m._impl.dof_hasfrictionloss) or np.any(m._impl.tendon_hasfrictionloss)) and not (
      m.opt.disableflags & DisableBit.FRICTIONLOSS):
    raise ValueError("linesearch closed_form does not handle friction loss, which this model has "
                     "(use scan, while or while_active)")
  mv = support.mul_m(m, d, ctx.search)
  jv = d._impl.efc_J @ ctx.search
  # the cost along the search, as in solver._linesearch: Gauss term + active rows' quadratics
  quad_gauss = jnp.stack((ctx.gauss, jnp.dot(ctx.search, ctx.Ma) - jnp.dot(ctx.search, d.qfrc_smooth),
                          0.5 * jnp.dot(ctx.search, mv)))
  quad = (jnp.stack((0.5 * ctx.Jaref * ctx.Jaref, jv * ctx.Jaref, 0.5 * jv * jv)) * d._impl.efc_D).T
  x0 = ctx.Jaref
  always = jnp.arange(x0.shape[0]) < d._impl.ne + d._impl.nf  # equality and friction rows
  crosses = ~always & (jv != 0)
  kinks = jnp.where(crosses, -x0 / jnp.where(crosses, jv, 1.0), 0.0)  # where a row turns on or off

  def coefficients(alphas):
    """The linear and quadratic coefficient of the cost's quadratic at each of ``alphas``."""
    active = always | (x0 + alphas[:, None] * jv < 0)
    active = active.astype(quad.dtype)
    return quad_gauss[1] + active @ quad[:, 1], quad_gauss[2] + active @ quad[:, 2]

  q1, q2 = coefficients(kinks)
  slope = q1 + 2 * kinks * q2  # the cost is convex, so its slope does not decrease along α
  inf = jnp.array(jnp.inf, x0.dtype)
  lo = jnp.max(jnp.where(crosses & (slope < 0), kinks, -inf))
  hi = jnp.min(jnp.where(crosses & (slope >= 0), kinks, inf))
  # a point strictly inside [lo, hi], where no row turns on or off: its quadratic is the cost there
  inside = jnp.where(jnp.isfinite(lo) & jnp.isfinite(hi), 0.5 * (lo + hi),
                     jnp.where(jnp.isfinite(lo), lo + jnp.maximum(1.0, jnp.abs(lo)),
                               jnp.where(jnp.isfinite(hi), hi - jnp.maximum(1.0, jnp.abs(hi)), 0.0)))
  q1, q2 = coefficients(inside[None])
  alpha = jnp.clip(-q1[0] / (2 * q2[0] + (q2[0] == 0) * mujoco.mjMINVAL), lo, hi)

  point = lambda a: solver._LSPoint.create(m, d, ctx, a, jv, quad, quad_gauss, 0.0, 0.0, 0.0, 0.0)
  improved = point(alpha).cost < point(jnp.zeros_like(alpha)).cost
  step = improved * alpha
  return ctx.replace(qacc=ctx.qacc + step * ctx.search, Ma=ctx.Ma + step * mv,
                     Jaref=ctx.Jaref + step * jv)


def _linesearch(m, d, ctx):
  """MJX's line search (or ``closed_form``); under ``while_active`` with its element's Newton
  condition at hand. The Newton body starts from the iterate its loop condition was just evaluated
  on, so this is that condition. (With ``iterations == 1`` MJX runs the body once without the
  condition.)"""
  if _LOOP.get() == "closed_form":
    return closed_form(m, d, ctx)
  if _LOOP.get() != "while_active" or m.opt.iterations == 1:
    return _STOCK_SEARCH(m, d, ctx)
  token = _RUNNING.set(solver_running(m, d, ctx))
  try:
    return _STOCK_SEARCH(m, d, ctx)
  finally:
    _RUNNING.reset(token)


def _dispatch(cond_fun, body_fun, init_val, max_iter):
  loop, running = _LOOP.get(), _RUNNING.get()
  if loop in ("scan", "closed_form"):
    return _STOCK(cond_fun, body_fun, init_val, max_iter)
  if loop == "while_active" and running is not None:
    return _while_loop(lambda val: running & cond_fun(val), body_fun, init_val, max_iter)
  return _while_loop(cond_fun, body_fun, init_val, max_iter)


def install() -> None:
  """Put the dispatcher in place of MJX's ``_while_loop_scan``, and ``_linesearch`` around MJX's
  (idempotent). Until ``use`` asks for another loop, traces get MJX's own scan. Raises RuntimeError
  if mujoco-mjx is not 3.17.x."""
  if solver._while_loop_scan is _dispatch:
    return
  require_supported(
      f"envs.mjx_linesearch patches MJX internals (solver._while_loop_scan) as they are in "
      f"mujoco-mjx {SUPPORTED_MJX}x",
      "Check that MJX's line search still calls it with (cond, body, init, max_iter), that "
      "solver.solve's body still calls solver._linesearch(m, d, ctx) and that its loop condition "
      "is still solver_running's, before updating the patch.")
  solver._while_loop_scan = _dispatch
  solver._linesearch = _linesearch


@contextlib.contextmanager
def use(loop: str) -> Iterator[None]:
  """MJX solvers traced inside this block run their line search with ``loop`` (``auto`` resolved
  on ``jax.default_backend()``)."""
  install()
  token = _LOOP.set(resolve(loop, jax.default_backend()))
  try:
    yield
  finally:
    _LOOP.reset(token)

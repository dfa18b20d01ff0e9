"""The physics' matrix products run in float32 (``EnvConfig.physics_precision``).

On NVIDIA GPUs from Ampere on, JAX's default precision lets XLA feed float32 products TF32 inputs
(10 mantissa bits), which takes MJX's physics far from Gymnasium's. A CPU computes float32 either
way, so what can be checked here is the trace: every dot_general the env step traces carries the
highest precision, whatever the process's default. Tracing only: nothing is compiled.
"""

import jax
import jax.numpy as jnp
import pytest
from jax.extend import core as jcore

import envs


def dot_precisions(jaxpr, out=None) -> list:
  """The ``precision`` of every dot_general in ``jaxpr`` and in the jaxprs nested in it (scan,
  while, cond, pjit bodies)."""
  out = [] if out is None else out
  for eqn in jaxpr.eqns:
    if eqn.primitive.name == "dot_general":
      out.append(eqn.params["precision"])
    for value in eqn.params.values():
      for sub in value if isinstance(value, (tuple, list)) else (value,):
        if isinstance(sub, jcore.ClosedJaxpr):
          dot_precisions(sub.jaxpr, out)
        elif isinstance(sub, jcore.Jaxpr):
          dot_precisions(sub, out)
  return out


def traced_step_precisions(env_name: str, **overrides) -> list:
  env = envs.make(env_name, mode="ctc", **overrides)
  state = jax.eval_shape(jax.vmap(env.reset), jax.ShapeDtypeStruct((2, 2), jnp.uint32))
  jaxpr = jax.make_jaxpr(jax.vmap(env.step))(state, jnp.zeros((2, env.action_size)))
  return dot_precisions(jaxpr.jaxpr)


@pytest.mark.parametrize("env_name", ["hopper", "ant"])
def test_every_physics_product_is_traced_at_the_highest_precision(env_name):
  """Ant also covers the products of mj_rnePostConstraint (its cfrc_ext), traced after the frames."""
  highest = traced_step_precisions(env_name)
  assert len(highest) > 50, len(highest)  # MJX's solver, mass matrix and kinematics
  assert set(highest) == {(jax.lax.Precision.HIGHEST, jax.lax.Precision.HIGHEST)}


def test_a_process_default_of_lower_precision_does_not_reach_the_physics():
  with jax.default_matmul_precision("bfloat16"):
    precisions = traced_step_precisions("hopper")
  assert set(precisions) == {(jax.lax.Precision.HIGHEST, jax.lax.Precision.HIGHEST)}

"""The physics' matrix products run at the precision EnvConfig.matmul_precision asks for.

On NVIDIA GPUs from Ampere on, JAX's default precision lets XLA feed float32 products TF32 inputs
(10 mantissa bits), which takes MJX's physics far from Gymnasium's (experiments/tf32_physics.py).
A CPU computes float32 either way, so what can be checked here is the trace: every dot_general the
env step traces carries the precision asked for, and ``default`` leaves it to JAX (no precision
set, as before the option). Tracing only: nothing is compiled.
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
def test_every_physics_product_is_traced_at_the_precision_asked(env_name):
  """Ant also covers the products of mj_rnePostConstraint (its cfrc_ext), traced after the frames."""
  highest = traced_step_precisions(env_name)  # the default
  assert len(highest) > 50, len(highest)  # MJX's solver, mass matrix and kinematics
  assert set(highest) == {(jax.lax.Precision.HIGHEST, jax.lax.Precision.HIGHEST)}
  if env_name == "hopper":  # (one env is enough for the other setting)
    default = traced_step_precisions(env_name, matmul_precision="default")
    assert len(default) == len(highest) and set(default) == {None}


def test_default_precision_follows_the_process_setting():
  """``default`` sets nothing, so a user's JAX_DEFAULT_MATMUL_PRECISION (here: the context) holds."""
  with jax.default_matmul_precision("highest"):
    precisions = traced_step_precisions("hopper", matmul_precision="default")
  assert set(precisions) == {(jax.lax.Precision.HIGHEST, jax.lax.Precision.HIGHEST)}


def test_unknown_precision_is_refused_before_compiling(capsys):
  with pytest.raises(ValueError, match="unknown matmul_precision 'tf32'; expected one of highest, default"):
    envs.make("hopper", matmul_precision="tf32")
  import train
  with pytest.raises(SystemExit) as refused:  # tyro names the choices
    train.main(["--env", "hopper", "--matmul-precision", "tf32"])
  assert refused.value.code == 2

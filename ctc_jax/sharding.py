"""Data-parallel placement over all visible devices: env batch, replay columns and sampled
batches are split along a 'batch' mesh axis; parameters stay replicated, so XLA all-reduces the
gradients. On one device every constraint is a no-op and the graph is the plain one."""

from __future__ import annotations

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P


class Placement:
  def __init__(self, devices=None):
    self.devices = list(jax.devices() if devices is None else devices)
    self.num_devices = len(self.devices)
    self.mesh = Mesh(np.array(self.devices), ("batch",)) if self.num_devices > 1 else None

  def split(self, tree, axis: int = 0):
    """Constrains every leaf of ``tree`` to be split over devices along ``axis``."""
    if self.mesh is None:
      return tree
    spec = NamedSharding(self.mesh, P(*([None] * axis), "batch"))
    return jax.tree.map(lambda x: jax.lax.with_sharding_constraint(x, spec), tree)

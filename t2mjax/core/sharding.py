"""The batch axis over devices: one 1-D 'batch' mesh, so one code path serves 1 or N devices."""

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec


class BatchSharding:
    def __init__(self, devices=None):
        self.devices = list(jax.devices() if devices is None else devices)
        mesh = Mesh(np.array(self.devices), ("batch",))
        self.replicated = NamedSharding(mesh, PartitionSpec())
        self.batched = NamedSharding(mesh, PartitionSpec("batch"))

    @property
    def count(self):
        return len(self.devices)

    def replicate(self, tree):
        return jax.device_put(tree, self.replicated)

    def shard(self, tree):
        """Every leaf split along its first axis (a multiple of the device count)."""
        return jax.device_put(tree, self.batched)

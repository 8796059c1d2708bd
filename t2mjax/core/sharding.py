"""The batch axis over devices: one 1-D 'batch' mesh, so one code path serves 1 or N devices; and joining
several processes with jax.distributed."""

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec


def initialize(coordinator_address=None, num_processes=None, process_id=None, shutdown_timeout_s=300):
    """Join a multi-process run (jax.distributed; None: JAX's own detection of SLURM, Open MPI or the
    JAX_COORDINATOR_ADDRESS variable). Call it before any other JAX work in the process. At exit a process
    waits up to shutdown_timeout_s for the others (JAX's shutdown barrier).

    CPU devices exchange across processes through gloo (the flag only concerns the CPU client, so it is
    harmless on accelerators).
    """
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    jax.distributed.initialize(coordinator_address=coordinator_address, num_processes=num_processes,
                               process_id=process_id, shutdown_timeout_seconds=shutdown_timeout_s)


class BatchSharding:
    def __init__(self, devices=None):
        # This process's devices: in a multi-process `t2mjax batch` each process runs its own jobs.
        self.devices = list(jax.local_devices() if devices is None else devices)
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

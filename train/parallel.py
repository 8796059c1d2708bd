"""Data parallelism with JAX's own runtime: a 1-D device mesh, the batch sharded along it, the state replicated.

No gradient exchange is written here: the global batch is one jax.Array (NamedSharding over the 'data'
axis), the train steps of train/steps.py are jitted as they are, and XLA's sharding propagation inserts the
all-reduces (gradients, losses, and the VQ's EMA codebook statistics, which are sums over the global
batch). The same code runs on one device, on N local devices, and on several processes joined with
`initialize` (each process then feeds its local rows, or every process the same global rows).
"""

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

DATA_AXIS = "data"


def initialize(coordinator_address, num_processes, process_id):
    """Join a multi-process run (jax.distributed, gloo CPU collectives: t2mjax.core.sharding.initialize); call it
    before any other JAX work in the process."""
    from t2mjax.core import sharding

    sharding.initialize(coordinator_address, num_processes, process_id)


def data_mesh(devices=None):
    """A 1-D mesh over `devices` (default: every device of every process) with the axis 'data'."""
    devices = jax.devices() if devices is None else list(devices)
    return Mesh(np.asarray(devices), (DATA_AXIS,))


def batch_sharding(mesh):
    return NamedSharding(mesh, PartitionSpec(DATA_AXIS))


def replicated(mesh):
    return NamedSharding(mesh, PartitionSpec())


def _check_divisible(name, shape, mesh):
    size = mesh.shape[DATA_AXIS]
    if not shape or shape[0] % size:
        raise ValueError(f"batch['{name}']: the batch axis ({shape[0] if shape else 'none'}) must be divisible by "
                         f"the {size} devices of the mesh")


def shard_batch(batch, mesh):
    """A batch dict of host arrays holding the GLOBAL batch (the same on every process) -> global jax.Arrays
    sharded along their first axis; each device receives only its rows."""
    sharding = batch_sharding(mesh)
    out = {}
    for name, value in batch.items():
        value = np.asarray(value)
        _check_divisible(name, value.shape, mesh)
        out[name] = jax.make_array_from_callback(value.shape, sharding, lambda index, value=value: value[index])
    return out


def shard_local_batch(local_batch, mesh):
    """Each process's own rows (a batch dict of host arrays) -> global jax.Arrays of all processes' rows, in
    process order: what a per-process data loader feeds."""
    sharding = batch_sharding(mesh)
    out = {}
    for name, value in local_batch.items():
        value = np.asarray(value)
        global_shape = (value.shape[0] * jax.process_count(),) + value.shape[1:]
        _check_divisible(name, global_shape, mesh)
        out[name] = jax.make_array_from_process_local_data(sharding, value, global_shape)
    return out


def replicate(tree, mesh):
    """Every leaf (arrays, PRNG keys) copied whole to every device of the mesh, across processes too."""
    sharding = replicated(mesh)

    def put(leaf):
        if isinstance(leaf, jax.Array) and jax.dtypes.issubdtype(leaf.dtype, jax.dtypes.prng_key):
            data = put(jax.random.key_data(leaf))
            return jax.random.wrap_key_data(data, impl=jax.random.key_impl(leaf))
        host = np.asarray(leaf)
        return jax.make_array_from_callback(host.shape, sharding, lambda index: host[index])

    return jax.tree_util.tree_map(put, tree)


def fetch(tree):
    """Host numpy copies of (replicated or fully addressable) outputs, also in a multi-process run."""

    def get(leaf):
        if not isinstance(leaf, jax.Array) or leaf.is_fully_addressable:
            return np.asarray(leaf)
        if leaf.is_fully_replicated:
            return np.asarray(leaf.addressable_data(0))
        from jax.experimental import multihost_utils

        return np.asarray(multihost_utils.process_allgather(leaf, tiled=True))

    return jax.tree_util.tree_map(get, tree)

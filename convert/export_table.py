"""The reverse of convert/table.py: Flax parameters -> torch state-dict entries, and the .pth writer.

An exporter builds its state dict through a StateDictWriter, one named helper per torch layer kind (the
inverse of KeyConsumer's: `linear` transposes back, `conv1d` transposes (2, 1, 0), `layer_norm` scale ->
weight, `embed`, `raw`), in the order the torch module registers them, so the file lists its keys as the
original does. `split_dense` undoes KeyConsumer.fused_linear.
"""

import os

import numpy as np

from t2mjax.core import staged_files


class StateDictWriter:
    def __init__(self, what):
        self.what = what
        self.state = {}

    def raw(self, key, array):
        """One entry, float32, as a contiguous copy (a transposed view would save its strides)."""
        if key in self.state:
            raise ValueError(f"{self.what}: key {key} written twice")
        self.state[key] = np.ascontiguousarray(np.asarray(array, np.float32))

    def linear(self, prefix, params, bias=True):
        """Dense kernel (in, out) -> torch Linear weight (out, in)."""
        self.raw(f"{prefix}.weight", np.asarray(params["kernel"]).T)
        if bias:
            self.raw(f"{prefix}.bias", params["bias"])

    def conv1d(self, prefix, params):
        """Flax Conv kernel (k, in, out) -> torch Conv1d weight (out, in, k)."""
        self.raw(f"{prefix}.weight", np.asarray(params["kernel"]).transpose(2, 1, 0))
        self.raw(f"{prefix}.bias", params["bias"])

    def layer_norm(self, prefix, params):
        self.raw(f"{prefix}.weight", params["scale"])
        self.raw(f"{prefix}.bias", params["bias"])

    def embed(self, prefix, params):
        self.raw(f"{prefix}.weight", params["embedding"])


def split_dense(params, parts):
    """A fused Dense (outputs side by side) -> `parts` Dense param dicts, in column order."""
    kernels = np.split(np.asarray(params["kernel"]), parts, axis=-1)
    biases = np.split(np.asarray(params["bias"]), parts, axis=-1)
    return [{"kernel": kernel, "bias": bias} for kernel, bias in zip(kernels, biases)]


def save_pth(path, wrapper_key, state, force=False):
    """torch.save({wrapper_key: state}) with tensors, written beside `path` and renamed into place."""
    import torch  # exporting writes a torch file; the library itself never imports torch

    path = os.path.abspath(path)
    if os.path.exists(path) and not force:
        raise FileExistsError(f"{path}: already exists (pass --force to overwrite)")
    tensors = {key: torch.from_numpy(value.copy()) for key, value in state.items()}
    with staged_files.staged_file(path) as staging:
        torch.save({wrapper_key: tensors}, staging)
    return path

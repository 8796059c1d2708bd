"""Mapping tables from torch state-dict keys to Flax parameters.

A converter builds its tree through a KeyConsumer: each torch key is taken once through a named helper
(`linear`, `fused_linear`, `conv1d`, `layer_norm`, `embed`, `raw`) or ignored by name, and `finish()` fails listing every
key that was neither, so a checkpoint of another layout never converts silently.
"""

import numpy as np


class KeyConsumer:
    def __init__(self, state_dict, what):
        self.state = dict(state_dict)
        self.what = what
        self.used = set()
        self.missing = []

    def has(self, key):
        return key in self.state

    def take(self, key):
        """The array under `key`, marked consumed; a missing key is recorded and reported by finish()."""
        if key not in self.state:
            self.missing.append(key)
            return None
        self.used.add(key)
        return np.asarray(self.state[key], dtype=np.float32)

    def ignore(self, key):
        """Mark `key` as knowingly unused (a recomputable buffer, an unused table)."""
        if key in self.state:
            self.used.add(key)

    def unexpected(self):
        return sorted(set(self.state) - self.used)

    def finish(self):
        """Raise a ValueError listing missing and unexpected keys, if any."""
        unexpected = self.unexpected()
        if self.missing or unexpected:
            lines = [f"{self.what}: the checkpoint does not have the expected key layout"]
            if self.missing:
                lines.append(f"missing keys ({len(self.missing)}): " + ", ".join(self.missing))
            if unexpected:
                lines.append(f"unexpected keys ({len(unexpected)}): " + ", ".join(unexpected))
            raise ValueError("\n".join(lines))

    # Named helpers, one per torch layer kind.

    def linear(self, prefix, bias=True):
        """torch Linear (out, in) -> Dense kernel (in, out)."""
        weight = self.take(f"{prefix}.weight")
        params = {"kernel": None if weight is None else weight.T}
        if bias:
            params["bias"] = self.take(f"{prefix}.bias")
        return params

    def fused_linear(self, prefixes):
        """Several torch Linears on the same input as one Dense: their outputs side by side, in `prefixes` order
        (a fused q/k/v projection). Any missing key leaves the kernel and bias None (finish() names the keys)."""
        parts = [self.linear(prefix) for prefix in prefixes]
        fused = {}
        for name in ("kernel", "bias"):
            values = [part[name] for part in parts]
            fused[name] = None if any(value is None for value in values) else np.concatenate(values, axis=-1)
        return fused

    def conv1d(self, prefix):
        """torch Conv1d (out, in, k) -> Flax Conv kernel (k, in, out)."""
        weight = self.take(f"{prefix}.weight")
        return {
            "kernel": None if weight is None else weight.transpose(2, 1, 0),
            "bias": self.take(f"{prefix}.bias"),
        }

    def layer_norm(self, prefix):
        """torch LayerNorm weight/bias -> Flax scale/bias."""
        return {"scale": self.take(f"{prefix}.weight"), "bias": self.take(f"{prefix}.bias")}

    def embed(self, prefix):
        """torch Embedding (num, dim) -> Flax Embed embedding (num, dim)."""
        return {"embedding": self.take(f"{prefix}.weight")}

    def raw(self, key):
        """A tensor copied as it is (a codebook buffer, a projection matrix)."""
        return self.take(key)

"""Reading the published .pth files: md5 check, safe unpickling, wrapper keys, `module.` prefixes, tensors to numpy."""

import os

from t2mjax.persistence.checkpoint import file_hash

# md5s of the published files (SYSTEM.md, model card), by the file's path relative to the assets directory.
KNOWN_MD5 = {
    "vqvae.pth": "85a2adf008fc6c6b49af011cfc8316bc",
    "GPT_t2m_window_walkjog_v1/net_last.pth": "43c16f5dbc8ddd0475032460a80136df",
    "ctrl_head_v18/ctrl_best.pth": "7c57187f330d0f382464d825422e6287",
}
TRUST_FLAG = "--trust-checkpoint"


def md5sum(path):
    return file_hash(path, "md5")


def verify_md5(path, expected):
    """Raise if the file's md5 is not `expected`; returns the md5."""
    actual = md5sum(path)
    if actual != expected:
        raise ValueError(f"{path}: md5 is {actual}, expected {expected} (a different or damaged file)")
    return actual


def harmless_globals():
    """What training scripts commonly pickle beside the weights and cannot run code: their argparse.Namespace,
    numpy scalars, dtypes and arrays (loaded through torch's own weights_only allow-list)."""
    import argparse

    import numpy as np

    core = np._core.multiarray
    dtype_classes = [getattr(np.dtypes, name) for name in dir(np.dtypes) if name.endswith("DType")]
    return [argparse.Namespace, core.scalar, core._reconstruct, np.ndarray, np.dtype, *dtype_classes]


# Advice in torch's and numpy's messages that would have a user load the file unsafely; never passed on.
UNSAFE_ADVICE = ("weights_only", "allow_pickle", "trust the source")


def _first_line(error):
    """The first line of an error's message, or its type name when that line gives unsafe advice."""
    line = str(error).strip().splitlines()[0] if str(error).strip() else ""
    return type(error).__name__ if not line or any(advice in line for advice in UNSAFE_ADVICE) else line


def load_checkpoint(path, trusted=False):
    """torch.load of `path` on the CPU. weights_only=True with the harmless_globals allowed, unless `trusted`
    (the user vouches for the file: it may run code). Every failure is one ValueError naming the file."""
    import pickle

    import torch  # converters only: the library itself never needs torch

    if not os.path.isfile(path):
        raise FileNotFoundError(f"{path}: checkpoint file not found")
    if trusted:
        try:
            return torch.load(path, map_location="cpu", weights_only=False)
        except Exception as error:  # any unpickling failure of a file the user trusts: say which file
            raise ValueError(f"{path}: not a readable PyTorch checkpoint ({type(error).__name__}: "
                             f"{_first_line(error)})") from None
    allowed = harmless_globals()
    try:
        with torch.serialization.safe_globals(allowed):
            return torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as error:
        blocked = _blocked_globals(path, allowed)
        if blocked:
            raise ValueError(
                f"{path}: the checkpoint pickles {', '.join(blocked)} beside its tensors; t2mjax loads checkpoints "
                f"with torch's weights_only=True, which refuses such objects because unpickling them can run code. "
                f"If you trust this file, convert it with {TRUST_FLAG}.") from None
        raise ValueError(f"{path}: not a readable PyTorch checkpoint: truncated, damaged or not written by "
                         f"torch.save ({_first_line(error)})") from None
    except (RuntimeError, EOFError, OSError, ValueError) as error:
        raise ValueError(f"{path}: not a readable PyTorch checkpoint: truncated, damaged or not written by "
                         f"torch.save ({type(error).__name__}: {_first_line(error)})") from None


def _blocked_globals(path, allowed):
    import torch

    names = {f"{g.__module__}.{g.__qualname__}" for g in allowed}
    try:
        found = torch.serialization.get_unsafe_globals_in_checkpoint(path)
    except Exception:  # not a zip checkpoint: nothing to name
        return []
    return sorted(name for name in found if name not in names)


def load_state_dict(path, wrapper_key=None, expected_md5=None, trusted=False):
    """Load a torch checkpoint as {key: np.ndarray}.

    `wrapper_key` ('net', 'trans', ...) is unwrapped when present (the wrapper's other entries, e.g. an
    optimizer state or the training arguments, are ignored); a bare state dict is accepted too. A `module.`
    prefix (DataParallel) is stripped.
    """
    if not os.path.isfile(path):
        raise FileNotFoundError(f"{path}: checkpoint file not found")
    if expected_md5 is not None:
        verify_md5(path, expected_md5)
    loaded = load_checkpoint(path, trusted)
    if isinstance(loaded, dict) and wrapper_key is not None and wrapper_key in loaded:
        loaded = loaded[wrapper_key]
    if not isinstance(loaded, dict):
        raise ValueError(f"{path}: expected a state dict (or {{{wrapper_key!r}: state dict}}), got {type(loaded).__name__}")
    state = {}
    for key, value in loaded.items():
        if not hasattr(value, "detach"):
            raise ValueError(f"{path}: entry {key!r} is not a tensor (it holds a {type(value).__name__}); the file's "
                             f"top-level keys are {sorted(map(str, loaded))[:8]}: a wrapped checkpoint whose wrapper "
                             f"key is not {wrapper_key!r}?")
        name = key[len("module."):] if key.startswith("module.") else key
        state[name] = value.detach().cpu().float().numpy() if value.is_floating_point() else value.detach().cpu().numpy()
    return state

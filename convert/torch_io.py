"""Reading the published .pth files: md5 check, wrapper keys, `module.` prefixes, tensors to numpy."""

import os

from t2mjax.checkpoint import file_hash

# md5s of the published files (SYSTEM.md, model card), by the file's path relative to the assets directory.
KNOWN_MD5 = {
    "vqvae.pth": "85a2adf008fc6c6b49af011cfc8316bc",
    "GPT_t2m_window_walkjog_v1/net_last.pth": "43c16f5dbc8ddd0475032460a80136df",
    "ctrl_head_v18/ctrl_best.pth": "7c57187f330d0f382464d825422e6287",
}


def md5sum(path):
    return file_hash(path, "md5")


def verify_md5(path, expected):
    """Raise if the file's md5 is not `expected`; returns the md5."""
    actual = md5sum(path)
    if actual != expected:
        raise ValueError(f"{path}: md5 is {actual}, expected {expected} (a different or damaged file)")
    return actual


def load_state_dict(path, wrapper_key=None, expected_md5=None):
    """Load a torch checkpoint as {key: np.ndarray}.

    `wrapper_key` ('net', 'trans', ...) is unwrapped when present; a bare state dict is accepted too. A
    `module.` prefix (DataParallel) is stripped. weights_only=True: a .pth is never allowed to run code.
    """
    import torch  # converters only: the library itself never needs torch

    if not os.path.isfile(path):
        raise FileNotFoundError(f"{path}: checkpoint file not found")
    if expected_md5 is not None:
        verify_md5(path, expected_md5)
    loaded = torch.load(path, map_location="cpu", weights_only=True)
    if isinstance(loaded, dict) and wrapper_key is not None and wrapper_key in loaded:
        loaded = loaded[wrapper_key]
    if not isinstance(loaded, dict):
        raise ValueError(f"{path}: expected a state dict (or {{{wrapper_key!r}: state dict}}), got {type(loaded).__name__}")
    state = {}
    for key, value in loaded.items():
        if not hasattr(value, "detach"):
            raise ValueError(
                f"{path}: entry {key!r} is a {type(value).__name__}, not a tensor; "
                f"is this a wrapped checkpoint whose wrapper key is not {wrapper_key!r}?"
            )
        name = key[len("module."):] if key.startswith("module.") else key
        state[name] = value.detach().cpu().float().numpy() if value.is_floating_point() else value.detach().cpu().numpy()
    return state

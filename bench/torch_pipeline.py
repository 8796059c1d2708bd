"""The PyTorch eager pipeline the benchmark compares t2mjax against, built from the same files the bundle is.

Axis letters: B batch, T frames, K waypoints, N body tokens, F body frames (4 N), C caption feature width.

Stages, each the published system's way of running it (no jit, no cache, fp32, torch.no_grad):
1. CLIP text: transformers' CLIPTextModelWithProjection(input_ids).text_embeds (the tokenizer is t2mjax's,
   the same ids on both sides).
2. Controller: tests/reference/controller.py, stepped one frame at a time from Python (batched over B).
3. Body GPT: tests/reference/gpt.py's own sample(): batch 1, the whole prefix recomputed at every step.
   END is disabled (its logit set to -inf before the softmax), so every call samples exactly
   block_size - 1 = 50 tokens, as t2mjax's sampler with min_tokens = max_tokens does: the sampled length
   is fixed and equal on both sides, not left to the random weights.
4. VQ decode: tests/reference/vq.py's decode (tokens -> [B, 4 N, 310] normalised features).
5. Body: un-normalise, scatter into 369 with ActiveDims / ConstFill, to the absolute root layout (numpy).
6. Recompose: tests/reference/recompose_np.py, one clip at a time (numpy, float64; on the CPU also when the
   models run on a GPU, as the published recompose does).

    pipe = TorchPipeline.from_assets(paths)              # paths from tests.synthetic_assets; device="cuda" too
    out = pipe.generate(["a person walks"], waypoints_BK3, mask_BK, T=200, seed=0)
"""

import os

import numpy as np
import torch

from convert.torch_io import load_state_dict
from t2mjax.text import tokenizer
from tests import synthetic_assets
from tests.reference import gpt as reference_gpt
from tests.reference.controller import ReferenceController
from tests.reference.recompose_np import recompose_reference
from tests.reference.vq import ReferenceVQVAE

FRAMES_PER_TOKEN = 4


class NoEndGPT(torch.nn.Module):
    """The reference GPT with END's logit at -inf: sample() then always runs its full block of steps."""

    def __init__(self, model):
        super().__init__()
        self.model = model
        self.block_size = model.block_size
        self.num_vq = model.num_vq

    def forward(self, idxs, clip_feature):
        logits = self.model(idxs, clip_feature)
        logits[..., self.num_vq] = float("-inf")
        return logits


def _torch_state(path, wrapper_key=None):
    return {key: torch.from_numpy(np.ascontiguousarray(value)) for key, value in load_state_dict(path, wrapper_key).items()}


def body_from_normalised(normalised_BFA, stats, root_mode):
    """[B, F, 310] normalised -> [B, F, 369] in the absolute root layout (numpy float32)."""
    active = np.asarray(stats["ActiveDims"])
    mean, std = np.asarray(stats["Mean"]), np.asarray(stats["Std"])
    if mean.shape[-1] == 369:
        mean, std = mean[active], std[active]
    inactive = np.setdiff1d(np.arange(369), active)
    body = np.empty(normalised_BFA.shape[:-1] + (369,), np.float32)
    body[..., active] = normalised_BFA * std + mean
    body[..., inactive] = stats["ConstFill"]
    if root_mode == "delta":
        body[..., [0, 2]] = np.cumsum(body[..., [0, 2]], axis=-2)
        theta = np.cumsum(np.arctan2(body[..., 4], body[..., 3]), axis=-1)
        body[..., 3], body[..., 4] = np.cos(theta), np.sin(theta)
    elif root_mode != "absolute":
        raise ValueError(f"root_mode: expected 'absolute' or 'delta', got {root_mode!r}")
    return body


class TorchPipeline:
    """The reference modules with the weights of one synthetic (or published-layout) asset directory."""

    def __init__(self, clip_model, controller, gpt_model, vq_model, stats, root_mode, face_sign=-1.0, fps=30.0,
                 device="cpu"):
        self.device = torch.device(device)
        self.clip = clip_model.eval().to(self.device)
        self.controller = controller.eval().to(self.device)
        self.gpt = NoEndGPT(gpt_model.eval()).eval().to(self.device)
        self.vq = vq_model.eval().to(self.device)
        self.stats = stats
        self.root_mode = root_mode
        self.face_sign = face_sign
        self.fps = fps

    @classmethod
    def from_assets(cls, paths, size="released", root_mode="absolute", device="cpu"):
        """paths: {'assets': dir, 'clip': dir} as tests.synthetic_assets.build_synthetic_assets returns."""
        assets = paths["assets"]
        clip_model = synthetic_assets.clip_model(size, 0)
        clip_model.load_state_dict(_torch_state(os.path.join(paths["clip"], "pytorch_model.bin")))
        controller = ReferenceController(**synthetic_assets.CONTROLLER_SIZES[size])
        controller.load_state_dict(_torch_state(os.path.join(assets, synthetic_assets.CONTROLLER_FILE)))
        gpt_model = reference_gpt.from_config(synthetic_assets.GPT_SIZES[size])
        gpt_model.load_state_dict(_torch_state(os.path.join(assets, synthetic_assets.GPT_FILE), "trans"))
        vq_model = ReferenceVQVAE(**synthetic_assets.VQ_SIZES[size])
        vq_model.load_state_dict(_torch_state(os.path.join(assets, synthetic_assets.VQ_FILE), "net"))
        stats = {name: np.load(os.path.join(assets, synthetic_assets.STATS_DIR, f"{name}.npy"))
                 for name in ("Mean", "Std", "ActiveDims", "ConstFill")}
        return cls(clip_model, controller, gpt_model, vq_model, stats, root_mode, device=device)

    def synchronize(self):
        """Wait for queued device work (a no-op on the CPU), so that wall-clock timing sees the work itself."""
        if self.device.type == "cuda":
            torch.cuda.synchronize(self.device)

    def _tensor(self, array, dtype=None):
        return torch.as_tensor(np.asarray(array) if not torch.is_tensor(array) else array, dtype=dtype).to(self.device)

    # ------------------------------------------------------------------ stages

    @torch.no_grad()
    def clip_text(self, token_ids_BL):
        """[B, 77] ids -> [B, C] float32 caption features (not normalised)."""
        return self.clip(input_ids=self._tensor(np.asarray(token_ids_BL, np.int64))).text_embeds.float()

    @torch.no_grad()
    def rollout(self, feats_BC, waypoints_BK3, mask_BK, T):
        """(P [B, T, 2], head [B, T], delta [B, T]) torch tensors."""
        return self.controller(self._tensor(feats_BC), self._tensor(waypoints_BK3), self._tensor(mask_BK), T)

    @torch.no_grad()
    def sample_tokens(self, feats_BC, generator):
        """[B, 50] token ids: the reference's batch-1 uncached multinomial sample(), once per row."""
        rows = [reference_gpt.Text2Motion_Transformer.sample(self.gpt, feat[None], True, generator)
                for feat in self._tensor(feats_BC)]
        return torch.cat(rows, dim=0)

    @torch.no_grad()
    def decode(self, ids_BN):
        """[B, N] ids -> [B, 4 N, 310] normalised features."""
        return self.vq.decode(self._tensor(ids_BN, torch.int64))

    def body(self, normalised_BFA):
        return body_from_normalised(np.asarray(normalised_BFA, np.float32), self.stats, self.root_mode)

    def recompose(self, body_BF_, P_BT2, head_BT, delta_BT):
        """([B, T, 369] float64, valid_len [B]): the numpy reference, clip by clip."""
        outs = [recompose_reference(body, P, head, delta, self.face_sign, fps=self.fps)
                for body, P, head, delta in zip(body_BF_, np.asarray(P_BT2), np.asarray(head_BT), np.asarray(delta_BT))]
        return np.stack([o[0] for o in outs]), np.array([o[1] for o in outs])

    # ------------------------------------------------------------------ the whole pipeline

    def generate(self, captions, waypoints_BK3, mask_BK, T, seed=0):
        """Captions + waypoints -> dict(features [B, T, 369], valid_len [B], ids [B, N], P [B, T, 2])."""
        generator = torch.Generator(self.device).manual_seed(seed)
        feats = self.clip_text(tokenizer.tokenize(list(captions)))
        P, head, delta = self.rollout(feats, waypoints_BK3, mask_BK, T)
        ids = self.sample_tokens(feats, generator)
        body = self.body(self.decode(ids).cpu().numpy())
        P, head, delta = (x.cpu().numpy() for x in (P, head, delta))
        features, valid_len = self.recompose(body, P, head, delta)
        return {"features": features, "valid_len": valid_len, "ids": ids.cpu().numpy(), "P": P}

"""The published layout -> one t2mjax bundle (what `t2mjax convert --assets DIR --clip FILE --out BUNDLE` runs).

    python -m convert.build_bundle --assets DIR --clip FILE --out BUNDLE [--force] [--no-md5-check]

The assets directory holds the model card's files:
    ctrl_head_v18/ctrl_best.pth  GPT_t2m_window_walkjog_v1/net_last.pth  vqvae.pth
    bones_stats/{Mean,Std,ActiveDims,ConstFill}.npy
and --clip names a CLIP text tower (OpenAI ViT-B-32.pt, or a transformers folder / file). Steps:
1. the three .pth files must have the published md5s (convert/torch_io.KNOWN_MD5); a mismatch is an error
   unless verify_md5=False (--no-md5-check), e.g. for the synthetic assets of tests/synthetic_assets.py;
2. the four converters' state-dict functions build each component's variables (the bundle is written once, by
   t2mjax.persistence.bundle.save_bundle, which checks the components against each other, reloads and compares);
3. the stats are read and validated, the root mode is read off Std.npy (motion.detect_root_mode) and logged.
The controller's max_frames (the engine's longest clip) is not in its weights: CONTROLLER_FIELDS sets it to
600, the model card's "Max frames (20-600)".
"""

import argparse
import os
import sys

import numpy as np

from convert import clip as convert_clip
from convert import controller as convert_controller
from convert import gpt as convert_gpt
from convert import vq as convert_vq
from convert.torch_io import KNOWN_MD5, TRUST_FLAG, load_state_dict, md5sum, verify_md5
from t2mjax.persistence import bundle
from t2mjax.geometry import motion
from t2mjax.geometry.angles import FACE_SIGN
from t2mjax.core import argtypes

CONTROLLER_FILE = "ctrl_head_v18/ctrl_best.pth"
GPT_FILE = "GPT_t2m_window_walkjog_v1/net_last.pth"
VQ_FILE = "vqvae.pth"
STATS_DIR = "bones_stats"
CONTROLLER_FIELDS = {"max_frames": 600}
FPS = 30.0


def _paths(assets):
    files = {"controller": CONTROLLER_FILE, "gpt": GPT_FILE, "vq": VQ_FILE}
    files.update({f"stats.{name}": f"{STATS_DIR}/{name}.npy" for name in bundle.STATS})
    missing = [rel for rel in files.values() if not os.path.isfile(os.path.join(assets, rel))]
    if missing:
        raise FileNotFoundError(f"assets: {assets} lacks {missing} (the published layout: "
                                f"{CONTROLLER_FILE}, {GPT_FILE}, {VQ_FILE}, {STATS_DIR}/*.npy)")
    return files


def _md5(path, rel, verify):
    if verify:
        return verify_md5(path, KNOWN_MD5[rel])
    return md5sum(path)


def read_stats(assets):
    stats = {}
    for name in bundle.STATS:
        path = os.path.join(assets, STATS_DIR, f"{name}.npy")
        try:
            stats[name] = np.load(path, allow_pickle=False)
        except ValueError as error:
            raise ValueError(f"stats: {path} is not a plain .npy array ({error})") from None
    return bundle.validate_stats(stats)


def build_bundle(assets, clip, out, force=False, verify_md5=True, gpt_heads=None, controller_fields=None, log=print,
                 trusted=False):
    """Convert the published layout under `assets` plus the CLIP checkpoint `clip` into the bundle `out`.

    Returns the loaded t2mjax.persistence.bundle.Bundle. Raises FileNotFoundError for a missing file, ValueError for an
    md5 mismatch (verify_md5=True), a key layout the converters do not know, or inconsistent components,
    FileExistsError when `out` exists and force is False. trusted=True loads the .pth files with
    weights_only=False (only for files the user trusts: torch_io.load_checkpoint).
    """
    assets = os.path.abspath(assets)
    if not os.path.isdir(assets):
        raise FileNotFoundError(f"assets: no directory at {assets}")
    if os.path.exists(out) and not force:
        raise FileExistsError(f"{os.path.abspath(out)}: already exists (pass force=True / --force to overwrite)")
    files = _paths(assets)
    full = {label: os.path.join(assets, rel) for label, rel in files.items()}
    md5s = {label: _md5(full[label], files[label], verify_md5) for label in ("controller", "gpt", "vq")}
    log(f"md5: {'verified against the published files' if verify_md5 else 'NOT verified (--no-md5-check)'}: "
        + ", ".join(f"{files[k]} {v}" for k, v in md5s.items()))

    state = load_state_dict(full["controller"], trusted=trusted)
    controller_variables = convert_controller.params_from_state_dict(state, what=full["controller"])
    fields = dict(CONTROLLER_FIELDS if controller_fields is None else controller_fields)
    controller_cfg = convert_controller.infer_config(state, **fields)

    state = load_state_dict(full["gpt"], wrapper_key="trans", trusted=trusted)
    heads, heads_from = convert_gpt.heads_from(gpt_heads, None)
    gpt_variables, gpt_cfg, report = convert_gpt.convert_state_dict(state, heads, what=full["gpt"])
    log(f"gpt: {gpt_cfg.num_layers} blocks per half, {gpt_cfg.embed_dim} d, heads {heads} ({heads_from})")
    if report["ignored_all_zero"]:
        log(f"gpt: ignored all-zero tensors outside the T2M layout: {report['ignored_all_zero']}")

    state = load_state_dict(full["vq"], wrapper_key=convert_vq.WRAPPER_KEY, trusted=trusted)
    vq_variables, vq_cfg = convert_vq.convert_state_dict(state, what=full["vq"])

    clip_source = convert_clip.resolve_checkpoint(clip)
    clip_variables, clip_cfg, clip_layout = convert_clip.state_dict_to_variables(
        convert_clip.load_clip_state_dict(clip_source, trusted=trusted), what=clip_source)
    log(f"clip: {clip_layout} layout, {clip_cfg.layers} layers, width {clip_cfg.width}, feature {clip_cfg.embed_dim}")

    stats = read_stats(assets)
    mode, reason = motion.detect_root_mode(stats["Std"], stats["ActiveDims"])
    log(f"root mode: {mode.value} ({reason})")

    sources = {label: {"file": files[label], "md5": md5} for label, md5 in md5s.items()}
    sources["clip"] = {"file": os.path.basename(clip_source), "md5": md5sum(clip_source)}
    for name in bundle.STATS:
        sources[f"stats.{name}"] = {"file": files[f"stats.{name}"], "md5": md5sum(full[f"stats.{name}"])}
    parts = {"clip": (clip_variables, clip_cfg, {"layout": clip_layout}), "vq": (vq_variables, vq_cfg, {}),
             "gpt": (gpt_variables, gpt_cfg, {"conversion": report}), "controller": (controller_variables, controller_cfg,
                            {"caption_features": convert_controller.CAPTION_FEATURES})}
    layout = {"root_mode": mode.value, "face_sign": FACE_SIGN, "fps": FPS}
    loaded = bundle.save_bundle(out, parts, stats, layout, sources, force=force)
    log(f"wrote {loaded.path}")
    return loaded


def main(argv=None):
    parser = argparse.ArgumentParser(prog="python -m convert.build_bundle", description=__doc__.split("\n\n")[0])
    parser.add_argument("--assets", required=True)
    parser.add_argument("--clip", required=True)
    parser.add_argument("--out", required=True)
    parser.add_argument("--force", action="store_true")
    parser.add_argument("--no-md5-check", action="store_true", help="accept .pth files that are not the published ones")
    parser.add_argument(TRUST_FLAG, action="store_true", help="unpickle the files fully (only for files you trust)")
    args = parser.parse_args(argv)

    def run():
        build_bundle(args.assets, args.clip, args.out, force=args.force, verify_md5=not args.no_md5_check,
                     trusted=args.trust_checkpoint)

    return argtypes.exit_status(run)


if __name__ == "__main__":
    sys.exit(main())

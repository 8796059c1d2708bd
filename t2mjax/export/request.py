"""The request file the exported passes read: one row padded as the engine pads it (docs/EXPORT.md).

Axis letters: B batch (padded), C caption feature width, K waypoints (the waypoint bucket).

The text encoder is not exported, so the caption's features are computed here, with the engine, and stored.
"""

import dataclasses

import numpy as np

from t2mjax.runtime import requests
from t2mjax.text.captions import features_of

REQUEST_FIELDS = ("caption", "waypoints", "mask", "T", "keys", "controller_caption")


def request_arrays(engine, caption, constraints, T, key, waypoints=None):
    """{field: array} of pipeline.Request for one row (controller_caption only when the controller reads its
    own features); `waypoints` pads K to that bucket instead of the request's own."""
    requests.check_caption(caption)
    requests.check_constraints(constraints, engine.max_waypoints)
    (T,) = requests.check_lengths(T, 1, engine.max_frames)
    features, _ = features_of(engine.captions, [caption])
    rows = requests.pad_batch(features, [constraints], [T], key, engine.sharding.count, engine.max_frames,
                              engine.max_waypoints)
    if waypoints is not None and waypoints != rows.waypoints.shape[1]:
        if waypoints < rows.waypoints.shape[1]:
            raise ValueError(f"waypoints: the bucket {waypoints} holds fewer than the request's "
                             f"{int(rows.mask.sum())} waypoints")
        extra = waypoints - rows.waypoints.shape[1]
        rows = dataclasses.replace(rows, waypoints=np.pad(rows.waypoints, ((0, 0), (0, extra), (0, 0))),
                             mask=np.pad(rows.mask, ((0, 0), (0, extra))))
    request = engine._request(rows, [caption])
    arrays = {field: np.asarray(getattr(request, field)) for field in REQUEST_FIELDS
              if getattr(request, field) is not None}
    return arrays, rows.frames


def save_request(path, arrays, frames):
    np.savez(path, frames=np.int32(frames), **arrays)

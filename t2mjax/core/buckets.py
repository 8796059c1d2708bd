"""The padded sizes jitted calls compile for: one executable per bucket, never one per request.

Every bucket rule of the project lives here, so the compile-count discipline has one home.
"""

FRAME_BUCKETS = (64, 128, 256, 400, 600)
WAYPOINT_BUCKETS = (16, 64, 256)
CONTEXT_BUCKETS = (16, 32)  # CLIP token lengths below the full context
SENTENCE_BUCKETS = (8, 16, 24, 32, 48, 64, 96, 128, 192)  # MiniLM lengths below max_seq_length
TOKEN_MULTIPLE = 16  # VQ decode: token counts round up to a multiple of this
MAX_BATCH = 1024  # the largest batch one call pads to: beyond it a request allocates gigabytes before failing


def _first_fitting(value, buckets, limit):
    """The smallest bucket >= value among those below `limit`, else `limit`."""
    for bucket in buckets:
        if value <= bucket < limit:
            return bucket
    return limit


def frame_bucket(frames, max_frames):
    """Controller steps and output frames: FRAME_BUCKETS below max_frames, then max_frames."""
    return _first_fitting(frames, FRAME_BUCKETS, max_frames)


def waypoint_bucket(count, max_waypoints):
    return _first_fitting(count, WAYPOINT_BUCKETS, max_waypoints)


def context_bucket(last_position, context_length):
    """CLIP: the shortest token length holding position `last_position` (the end-of-text token)."""
    return _first_fitting(last_position + 1, CONTEXT_BUCKETS, context_length)


def sentence_bucket(length, max_length):
    """MiniLM: the shortest token length holding `length` tokens ([CLS] ... [SEP])."""
    return _first_fitting(length, SENTENCE_BUCKETS, max_length)


def power_of_two(size):
    """The next power of two >= size (>= 1)."""
    return 1 << max(0, int(size) - 1).bit_length()


def batch_bucket(batch, num_devices=1):
    """Next power of two, then up to a multiple of the device count (one code path for 1 or N devices)."""
    return -(-power_of_two(batch) // num_devices) * num_devices


def token_bucket(num_tokens, multiple=TOKEN_MULTIPLE):
    """The next multiple of `multiple` (50 -> 64 with 16)."""
    return -(-max(1, int(num_tokens)) // multiple) * multiple

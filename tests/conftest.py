import os
import pathlib

import pytest

REPO = pathlib.Path(__file__).resolve().parents[1]
# CI lays shared/ beside the clone; T2MJAX_SHARED points elsewhere when needed.
SHARED = pathlib.Path(os.environ.get("T2MJAX_SHARED", REPO.parent / "shared"))
EXAMPLES = SHARED / "data" / "kimodo-soma30-examples"
CLIP_NAMES = sorted(p.name for p in EXAMPLES.glob("0*") if (p / "motion.npz").exists())


@pytest.fixture(scope="session")
def examples_dir():
    if not EXAMPLES.is_dir():
        raise FileNotFoundError(f"shared example clips not found at {EXAMPLES}; set T2MJAX_SHARED")
    return EXAMPLES

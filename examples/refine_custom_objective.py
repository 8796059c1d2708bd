"""Refine a generated clip against objectives of your own (docs/REFINE.md): keep the right hand at a height, and
keep every joint out of a circle on the floor that the path walks through, beside the built-in objectives.

    python examples/refine_custom_objective.py [--bundle BUNDLE] [--frames 120] [--steps 100]

An objective is any jnp function of a t2mjax.runtime.objectives.Refined batch (joints [B, T, J, 3], features, the
refined path, timing and yaw, valid_frames) returning one value per clip. Define it at module level: the
refinement compiles once per set of objective functions. Prints every objective before -> after.
"""

import argparse

import jax
import jax.numpy as jnp

import t2mjax
from t2mjax.geometry import skeleton
from t2mjax.runtime import objectives, refine
from t2mjax.core.numerics import masked_mean, safe_norm

RIGHT_HAND = skeleton.JOINT_INDEX["RightHand"]
HAND_HEIGHT = 1.3  # m: about shoulder height, a hand raised to wave
CIRCLE_CENTRE = (0.1, 1.5)  # m (x, z): on the straight path from (0, 0) to (0, 3)
CIRCLE_RADIUS = 0.4  # m


def hand_height(refined):
    """Mean |right hand height - HAND_HEIGHT| (m) over the valid frames."""
    error = jnp.abs(refined.joints[..., RIGHT_HAND, 1] - HAND_HEIGHT)
    return masked_mean(error, refined.valid_frames, axis=-1)


def circle_intrusion(refined):
    """Mean over the valid frames of how deep (m) the deepest joint stands inside the circle (0 outside)."""
    distance = safe_norm(refined.joints[..., (0, 2)] - jnp.asarray(CIRCLE_CENTRE, refined.joints.dtype))
    depth = jnp.max(jax.nn.relu(CIRCLE_RADIUS - distance), axis=-1)
    return masked_mean(depth, refined.valid_frames, axis=-1)


CUSTOM = (objectives.Objective("hand_height", hand_height, 5.0, "m"),
          objectives.Objective("circle_intrusion", circle_intrusion, 50.0, "m"))


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--bundle", default=None, help="bundle directory (default: the packaged default model)")
    parser.add_argument("--frames", type=int, default=120)
    parser.add_argument("--steps", type=int, default=100)
    args = parser.parse_args(argv)
    engine = t2mjax.Engine.load(t2mjax.default_bundle(args.bundle))
    path = t2mjax.from_waypoints([(0, 0.0, 0.0), (args.frames - 1, 0.0, 3.0)])
    clip = engine.generate(["a person walks forward"], [path], args.frames, jax.random.key(0), cleanup=False)[0]
    # The pelvis height joins the free inputs: nothing else can raise a hand.
    refined = engine.refine([clip], objectives=objectives.DEFAULT + CUSTOM, steps=args.steps,
                            options=refine.RefineOptions(free=refine.PARAMETERS), cleanup=False)[0]
    for note in refined.notes[len(clip.notes):]:
        print(note)


if __name__ == "__main__":
    main()

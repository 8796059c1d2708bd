"""t2mjax: path-controllable text-to-motion in JAX/Flax.

A caption and waypoints (frame, x, z) go in; a GRU controller rolls out a root path, a T2M-GPT body model
supplies the gait, and a parameter-free recompose puts the body on the path. See README.md.
"""

__version__ = "0.1.0"

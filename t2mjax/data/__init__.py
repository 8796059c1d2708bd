"""Real motion in: readers, the built dataset on disk, mirroring, normalisation stats, grain loaders.

Formats, the dataset layout and the rules: docs/DATA.md. Modules: readers (Kimodo folders, 369-d files,
SOMA-30 BVH, HumanML3D trees), retarget (other BVH rigs onto SOMA-30: docs/RETARGET.md), resample
(BVH frame rates down to 30 fps), records (what a reader returns, named skip reasons), encode (batched
369-d encoding), mirror, build (`t2mjax data build`), store (the built dataset), stats (bones_stats),
transforms + loader (grain), cli. Importing this package loads nothing heavy; `t2mjax --help` imports
t2mjax.data.cli.
"""

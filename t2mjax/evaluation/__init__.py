"""`t2mjax eval`: the path-following benchmark on real clips (docs/EVALUATION.md).

Modules: modes (the five waypoint modes), cases (build, write and read benchmark cases in Kimodo's constraints
JSON), caption_features (captions -> a controller's caption features), batches (cases -> padded bucket arrays),
systems (gt, recompose-gt, controller, naive, engine), scoring (every metric of a bucket in one jitted call),
runner (systems x cases, with and without the foot cleanup), report (tables, JSON lines), plots, cli.
"""

"""The runtime: the jitted passes, request rules, the Engine, streaming, continuation, refinement, and the files of a generate/batch run."""

"""Persistence: orbax checkpoints, the component format, bundles and their assembly, the packaged default model."""

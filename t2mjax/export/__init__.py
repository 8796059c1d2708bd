"""`t2mjax export BUNDLE --format onnx|stablehlo --out DIR`: the engine's passes as files that run without
t2mjax (docs/EXPORT.md): StableHLO through jax.export (stablehlo.py), ONNX graphs through jax2onnx
(onnx_graphs.py), and the request file both read (request.py)."""

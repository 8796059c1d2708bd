"""Test doubles that need neither torch nor a checkout: tiny configs and a synthetic bundle built in JAX alone.

The library never imports tests/; tests, benchmarks and the demo import this package instead.
"""

"""Foundations every layer may use: config round trip, numerics, buckets, the batch mesh, attention, staged files, argparse types (no models, no formats)."""

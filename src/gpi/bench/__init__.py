"""Benchmarks (not unit tests): `gpi bench latency`."""

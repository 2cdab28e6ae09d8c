"""Synthetic sensors and plants used as ground truth by tests and benchmarks."""

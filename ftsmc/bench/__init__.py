"""Benchmarks (`ftsmc bench`): each figure is a ratio against a reference run in one process."""

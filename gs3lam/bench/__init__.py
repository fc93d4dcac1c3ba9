"""Benchmark helpers: a procedural test scene and timing utilities (no native code needed)."""

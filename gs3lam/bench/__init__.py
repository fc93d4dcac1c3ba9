"""Benchmarks (gs3lam-bench): the box-room scene, timing and memory, the peer adapters and
their image check, the raster / SLAM / map-FPS runners and the report (tables, JSON, chart)."""

"""Benchmarks across the stages: station, data collection, models, control, accelerator."""

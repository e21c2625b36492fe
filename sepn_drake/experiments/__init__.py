"""Experiments: the runs that drive the servo: closed-loop runs, sweeps, tasks, the main job."""

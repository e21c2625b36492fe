#!/usr/bin/env python
"""One controller step's compute time, PoseMPC against Gauss-Newton, interleaved on the same
poses so that both see the same machine load.

    python studies/mpc/mpc_step_timing.py [--model oracle|CKPT] [--task 0] [--repeats 20]

The poses are the pose source's at the task's start and goal (the encoder is not timed:
it is the same for both methods); each repeat times one Gauss-Newton step and one PoseMPC
step from a fresh state (PoseMPC's first step, the costliest: no warm start), on one torch
and BLAS thread as in the closed loop. Prints the median and minimum of each, in ms.
"""

import argparse
import time

import numpy as np

from sepn_drake.config import DIAGRAMS_DIR, load_station_config
from sepn_drake.control.runtimes import compute_threads
from sepn_drake.control.servo_logic import MPCLogic, PoseProblem, ServoLogic, ServoState
from sepn_drake.control.servo_models import KinematicTransition, LearnedTransition
from sepn_drake.experiments.closed_loop import (
    build_servo_diagram,
    load_servo_model,
    servo_config_for,
)
from sepn_drake.sim.station import set_arm_positions, station_plant
from sepn_drake.task_set import load_tasks


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--model", default="oracle")
    parser.add_argument("--config", default=str(DIAGRAMS_DIR / "sim.yaml"))
    parser.add_argument("--tasks", default=str(DIAGRAMS_DIR / "tasks.yaml"))
    parser.add_argument("--task", type=int, default=0)
    parser.add_argument("--repeats", type=int, default=20)
    args = parser.parse_args(argv)
    config = load_station_config(args.config)
    model = load_servo_model(args.model, config)
    task = load_tasks(args.tasks)[args.task]
    servo = servo_config_for(model, "mpc")
    loop = build_servo_diagram(config, model, servo)
    context = loop.diagram.CreateDefaultContext()
    station_context = loop.station.GetMyMutableContextFromRoot(context)
    source_context = loop.goal_source.get_system().GetMyContextFromRoot(context)
    poses = {}
    for end in ("goal", "start"):
        set_arm_positions(loop.station, station_context, getattr(task, end))
        poses[end] = np.array(loop.goal_source.Eval(source_context), copy=True)
    dt = 1.0 / servo.rate_hz
    transition = (KinematicTransition(station_plant(loop.station), dt) if model.net is None
                  else LearnedTransition(model.net, model.horizon(dt)))
    logics = {"gn": ServoLogic(servo_config_for(model, "gn")), "mpc": MPCLogic(servo, transition)}
    times = {name: [] for name in logics}
    with compute_threads(servo.runtime.threads):  # torch and NumPy on the closed loop's threads
        for _ in range(args.repeats):
            for name, logic in logics.items():
                residuals = transition.residuals(poses["start"], poses["goal"], logic.joints)
                problem = PoseProblem(residuals, poses["start"], poses["goal"])
                start = time.perf_counter()
                logic.step(ServoState(), problem)
                times[name].append(1e3 * (time.perf_counter() - start))
    for name, t in times.items():
        print(f"{args.model} {name}: median {np.median(t):.1f} ms, min {np.min(t):.1f} ms "
              f"({args.repeats} steps)")


if __name__ == "__main__":
    main()

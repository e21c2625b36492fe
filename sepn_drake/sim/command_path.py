"""The station's command path: ``baxter.velocity_command`` (through the noisy command
channel when noise is on) -> a velocity integrator clamped to the joint limits -> the PD
actuators' desired state; and the measured joint state split into positions and
velocities.

``add_command_path`` builds it into a DiagramBuilder around the plant of ``arm.add_arm``
(``make_station`` and the push oracle's plant model); ``command_in_frame`` reads what
reaches the arm.
"""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import Diagram, DiagramBuilder, LeafSystem
from pydrake.systems.primitives import (
    Adder,
    Demultiplexer,
    Gain,
    MatrixGain,
    Multiplexer,
    Saturation,
    ZeroOrderHold,
)

from ..config import NUM_JOINTS, StationConfig
from .arm import arm_limits
from .noise import NoisyCommandChannel


class _FiniteCommandCheck(LeafSystem):
    """Passes the velocity command through, refusing a NaN or infinite one with an error.

    Its output depends on its input only (not on time), so Drake caches it: the check runs
    once per new command value, not on every integrator tick.
    """

    def __init__(self, n: int):
        super().__init__()
        self._n = n
        self._command = self.DeclareVectorInputPort("velocity_command", n)
        self.DeclareVectorOutputPort(
            "velocity_command", n, self._calc,
            prerequisites_of_calc={self.input_port_ticket(self._command.get_index())})

    def _calc(self, context, output):
        v = self._command.Eval(context)
        if not np.all(np.isfinite(v)):
            raise ValueError(f"baxter.velocity_command holds a non-finite value {v.tolist()} "
                             f"at t = {context.get_time():.4f} s; it was not integrated. "
                             "Send finite joint velocities (rad/s).")
        output.SetFromVector(v)


class VelocityCommandIntegrator(Diagram):
    """Integrates joint-velocity commands into position commands clamped to joint limits.

    Every ``period`` (first at t = 0): q <- clip(q + period v, lower, upper) and the
    velocity actually applied v_a <- (q_new - q) / period (zero on a joint held at a
    limit). Outputs the position command q and the PD desired state [q, v_a]. A NaN or
    infinite command is refused with an error instead of being integrated.

    Built from Drake's C++ systems (a Python callback at 250 Hz would cost most of a
    station step): two ZeroOrderHolds (q and v_a, the discrete state, updated together from
    the pre-update values) around Gain, Adder and Saturation.
    """

    def __init__(self, lower, upper, period: float):
        super().__init__()
        lower, upper = np.asarray(lower, float), np.asarray(upper, float)
        n = len(lower)
        self._n, self._lower, self._upper = n, lower, upper
        b = DiagramBuilder()
        check = b.AddNamedSystem("finite_check", _FiniteCommandCheck(n))
        step = b.AddNamedSystem("step", Gain(period, n))  # period * v
        add = b.AddNamedSystem("add", Adder(2, n))  # q + period * v
        clamp = b.AddNamedSystem("clamp", Saturation(lower, upper))
        self._q = b.AddNamedSystem("q", ZeroOrderHold(period, n))
        pair = b.AddNamedSystem("q_new_and_q", Multiplexer([n, n]))
        diff = b.AddNamedSystem("difference", MatrixGain(np.hstack([np.eye(n), -np.eye(n)])))
        rate = b.AddNamedSystem("rate", Gain(1.0 / period, n))  # (q_new - q) / period
        self._v = b.AddNamedSystem("v_applied", ZeroOrderHold(period, n))
        desired = b.AddNamedSystem("desired_state", Multiplexer([n, n]))
        b.Connect(check.get_output_port(), step.get_input_port())
        b.Connect(self._q.get_output_port(), add.get_input_port(0))
        b.Connect(step.get_output_port(), add.get_input_port(1))
        b.Connect(add.get_output_port(), clamp.get_input_port())
        b.Connect(clamp.get_output_port(), self._q.get_input_port())
        b.Connect(clamp.get_output_port(), pair.get_input_port(0))
        b.Connect(self._q.get_output_port(), pair.get_input_port(1))
        b.Connect(pair.get_output_port(), diff.get_input_port())
        b.Connect(diff.get_output_port(), rate.get_input_port())
        b.Connect(rate.get_output_port(), self._v.get_input_port())
        b.Connect(self._q.get_output_port(), desired.get_input_port(0))
        b.Connect(self._v.get_output_port(), desired.get_input_port(1))
        b.ExportInput(check.get_input_port(), "velocity_command")
        b.ExportOutput(self._q.get_output_port(), "position_commanded")
        b.ExportOutput(desired.get_output_port(), "desired_state")
        b.BuildInto(self)

    def set_positions(self, context, q) -> None:
        q = np.asarray(q, float)
        if q.shape != (self._n,) or not np.all(np.isfinite(q)):
            raise ValueError(f"commanded positions must be {self._n} finite values, got {q}.")
        q = np.clip(q, self._lower, self._upper)
        self._q.SetVectorState(self.GetMutableSubsystemContext(self._q, context), q)
        self._v.SetVectorState(self.GetMutableSubsystemContext(self._v, context),
                               np.zeros(self._n))


def add_command_path(builder, config: StationConfig, plant, instance, noise_seed: int):
    """Velocity command (through the noisy channel when noise is on) -> integrator -> PD
    desired state; exports the command input and the position command."""
    integrator = builder.AddNamedSystem(
        "velocity_integrator",
        VelocityCommandIntegrator(*arm_limits(plant, instance), config.arm.command_period))
    builder.Connect(integrator.GetOutputPort("desired_state"),
                    plant.get_desired_state_input_port(instance))
    command_input = integrator.get_input_port()
    if config.noise.enabled:
        channel = builder.AddNamedSystem("command_channel", NoisyCommandChannel(
            config.noise, config.camera.fps, noise_seed, NUM_JOINTS))
        builder.Connect(channel.get_output_port(), command_input)
        command_input = channel.get_input_port()
    builder.ExportInput(command_input, "baxter.velocity_command")
    builder.ExportOutput(integrator.GetOutputPort("position_commanded"),
                         "baxter.position_commanded")
    demux = builder.AddNamedSystem("state_demux", Demultiplexer([NUM_JOINTS, NUM_JOINTS]))
    builder.Connect(plant.get_state_output_port(instance), demux.get_input_port())
    builder.ExportOutput(demux.get_output_port(0), "baxter.position_measured")
    builder.ExportOutput(demux.get_output_port(1), "baxter.velocity_measured")


def command_in_frame(station, station_context, frame: int) -> np.ndarray:
    """The velocity command that reaches the arm during camera frame ``frame``, read at
    the frame's start with the frame's command on ``baxter.velocity_command``: that
    command itself on a clean station, late and noisy through the noisy one."""
    if station.HasSubsystemNamed("command_channel"):
        channel = station.GetSubsystemByName("command_channel")
        return channel.command_in_frame(station.GetSubsystemContext(channel, station_context),
                                        frame)
    return station.GetInputPort("baxter.velocity_command").Eval(station_context)

"""The station diagram: ports, velocity-command tracking, limits, bad input."""

import copy

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem
from pydrake.systems.primitives import ConstantVectorSource, VectorLogSink

from sepn_drake.config import ConfigError, load_station_config
from sepn_drake.sim.camera import CameraGeometry, depth_to_xyz
from sepn_drake.sim.station import joint_limits, make_station, set_arm_positions

PORTS_OUT = ["baxter.position_commanded", "baxter.position_measured",
             "baxter.velocity_measured", "baxter.link_poses_in_camera", "sensor.depth_image",
             "sensor.label_image", "sensor.part_image", "camera.depth_image",
             "camera.point_cloud_image", "camera.part_image", "camera.part_share",
             "camera.part_moments", "camera.pose"]


def _run_constant_command(config, velocity, duration):
    builder = DiagramBuilder()
    station = builder.AddSystem(make_station(config))
    source = builder.AddSystem(ConstantVectorSource(np.asarray(velocity, float)))
    builder.Connect(source.get_output_port(), station.GetInputPort("baxter.velocity_command"))
    measured = builder.AddSystem(VectorLogSink(7))
    commanded = builder.AddSystem(VectorLogSink(7))
    builder.Connect(station.GetOutputPort("baxter.position_measured"),
                    measured.get_input_port())
    builder.Connect(station.GetOutputPort("baxter.position_commanded"),
                    commanded.get_input_port())
    diagram = builder.Build()
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    set_arm_positions(station, station.GetMyMutableContextFromRoot(context),
                      config.arm.initial_positions)
    simulator.AdvanceTo(duration)
    return (station, measured.FindLog(context), commanded.FindLog(context))


def test_exported_ports(station):
    assert station.GetInputPort("baxter.velocity_command").size() == 7
    for name in PORTS_OUT:
        assert station.HasOutputPort(name), name
    for name in ("plant", "scene_graph", "camera", "resize", "velocity_integrator"):
        assert station.HasSubsystemNamed(name)


def test_measured_angle_tracks_integrated_command(sim_config):
    velocity = np.array([1.0, -1.0, 1.0, -1.0, 1.0, -1.0, 1.0])  # rad/s on every joint
    _, measured, commanded = _run_constant_command(sim_config, velocity, 0.6)
    t = measured.sample_times()
    error_deg = np.degrees(np.abs(measured.data() - commanded.data()))[:, t > 0.2]
    assert error_deg.max() < 2.0, error_deg.max(axis=1)
    # The command really is the integral of the input.
    q0 = np.asarray(sim_config.arm.initial_positions)
    np.testing.assert_allclose(commanded.data()[:, -1], q0 + velocity * t[-1], atol=0.01)


def test_commanded_positions_never_leave_the_limits(sim_config):
    station, measured, commanded = _run_constant_command(sim_config, np.full(7, 4.0), 1.5)
    lower, upper = joint_limits(station)
    assert np.all(commanded.data() >= lower[:, None] - 1e-12)
    assert np.all(commanded.data() <= upper[:, None] + 1e-12)
    np.testing.assert_allclose(commanded.data()[:, -1], upper)  # driven into the limit


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_non_finite_command_is_refused(sim_config, bad):
    velocity = np.zeros(7)
    velocity[3] = bad
    with pytest.raises(Exception, match="non-finite"):
        _run_constant_command(sim_config, velocity, 0.01)


def test_setting_positions_outside_limits_is_refused(station):
    context = station.CreateDefaultContext()
    with pytest.raises(ValueError, match="right_e1"):
        set_arm_positions(station, context, [0, 0, 0, -1.0, 0, 0, 0])


def test_unknown_config_key_is_named(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text("camera:\n  widht: 80\n")
    with pytest.raises(ConfigError, match="widht"):
        load_station_config(path)


def test_wrong_length_setting_is_named(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text("arm:\n  kp: [1.0, 2.0]\n")
    with pytest.raises(ValueError, match="arm.kp"):
        load_station_config(path)


def test_point_cloud_and_link_poses_agree_with_the_plant(station, sim_config):
    context = station.CreateDefaultContext()
    set_arm_positions(station, context, sim_config.arm.initial_positions)
    sensor_depth = station.GetOutputPort("sensor.depth_image").Eval(context).data[:, :, 0]
    assert sensor_depth.shape == (sim_config.camera.sensor_height,
                                  sim_config.camera.sensor_width)
    xyz = station.GetOutputPort("camera.point_cloud_image").Eval(context)
    assert xyz.shape == (3, sim_config.camera.height, sim_config.camera.width)
    # Each model pixel is the mean of its 4x4 block of sensor points (all valid here: the
    # room fills the view).
    sensor_xyz = depth_to_xyz(sensor_depth,
                              CameraGeometry.from_config(sim_config.camera).sensor)
    assert (sensor_xyz[2] > 0).all()
    blocks = sensor_xyz.reshape(3, xyz.shape[1], 4, xyz.shape[2], 4).mean(axis=(2, 4))
    np.testing.assert_allclose(xyz, blocks, atol=1e-6)
    depth = station.GetOutputPort("camera.depth_image").Eval(context).data[:, :, 0]
    np.testing.assert_array_equal(depth, xyz[2])
    poses = station.GetOutputPort("baxter.link_poses_in_camera").Eval(context)
    plant = station.GetSubsystemByName("plant")
    plant_context = station.GetSubsystemContext(plant, context)
    X_WC = station.GetOutputPort("camera.pose").Eval(context)
    X_WL = plant.EvalBodyPoseInWorld(plant_context, plant.GetBodyByName("right_wrist"))
    np.testing.assert_allclose(poses[6], (X_WC.inverse() @ X_WL).GetAsMatrix4(), atol=1e-12)
    # The camera sees the wrist in front of it.
    assert poses[6][2, 3] > 0.3


def test_noisy_station_perturbs_depth_and_commands_not_ground_truth():
    from sepn_drake.config import DIAGRAMS_DIR

    config = load_station_config(DIAGRAMS_DIR / "noisy.yaml")
    assert config.noise.enabled and config.noise.command_latency_frames >= 1
    clean_config = copy.deepcopy(config)
    clean_config.noise.enabled = False
    clean, noisy = make_station(clean_config), make_station(config, noise_seed=1)
    outputs = {}
    for name, station in (("clean", clean), ("noisy", noisy)):
        context = station.CreateDefaultContext()
        set_arm_positions(station, context, config.arm.initial_positions)
        outputs[name] = [station.GetOutputPort(p).Eval(context).data[:, :, 0].copy()
                         if p.endswith("depth_image") else station.GetOutputPort(p).Eval(context)
                         .copy() for p in ("sensor.depth_image", "camera.depth_image",
                                           "sensor.part_image", "baxter.link_poses_in_camera")]
    (d0, m0, p0, T0), (d1, m1, p1, T1) = outputs["clean"], outputs["noisy"]
    ok = np.isfinite(d0) & (d0 > 0) & (d1 > 0)
    sensor_error = np.abs(d1 - d0)[ok]
    assert 0.0005 < np.median(sensor_error) < 0.02  # millimetres of axial noise
    assert 0.005 < np.mean((d1 == 0) & (d0 > 0)) < 0.2  # dropped pixels
    # The noise is the sensor's: the area average of 16 sensor pixels reduces it.
    model_error = np.abs(m1 - m0)[(m0 > 0) & (m1 > 0)]
    assert np.median(model_error) < 0.5 * np.median(sensor_error)
    np.testing.assert_array_equal(p0, p1)  # ground truth exact
    np.testing.assert_array_equal(T0, T1)
    # One frame of latency: a step command reaches the integrator a frame later.
    simulator = Simulator(noisy)
    context = simulator.get_mutable_context()
    set_arm_positions(noisy, context, config.arm.initial_positions)
    noisy.GetInputPort("baxter.velocity_command").FixValue(context, np.full(7, 1.0))
    simulator.AdvanceTo(0.5 / config.camera.fps)
    moved = noisy.GetOutputPort("baxter.position_commanded").Eval(context) - \
        config.arm.initial_positions
    assert np.abs(moved).max() < 0.005  # still the zero command in flight
    simulator.AdvanceTo(3.0 / config.camera.fps)
    moved = noisy.GetOutputPort("baxter.position_commanded").Eval(context) - \
        config.arm.initial_positions
    assert moved.min() > 0.02


class LeafVelocityCommandIntegrator(LeafSystem):
    """The Python integrator the station used before ``VelocityCommandIntegrator`` (the
    reference of the equivalence test): integrates joint-velocity commands into position
    commands clamped to joint limits.

    State (discrete, in the Context): the commanded positions and the velocity actually
    applied (zeroed on a joint held at a limit). Outputs the position command and the PD
    desired state [q_d, v_d]. A NaN or infinite command is refused with an error instead of
    being integrated.
    """

    def __init__(self, lower, upper, period: float):
        super().__init__()
        self._lower = np.asarray(lower, float)
        self._upper = np.asarray(upper, float)
        self._period = period
        n = len(self._lower)
        self._n = n
        self._command = self.DeclareVectorInputPort("velocity_command", n)
        self._state = self.DeclareDiscreteState(2 * n)
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._integrate)
        self.DeclareVectorOutputPort("position_commanded", n, self._calc_position,
                                     prerequisites_of_calc={self.xd_ticket()})
        self.DeclareStateOutputPort("desired_state", self._state)

    def _integrate(self, context, discrete_state):
        x = context.get_discrete_state(self._state).get_value()
        q = x[:self._n]
        if not self._command.HasValue(context):
            v = np.zeros(self._n)
        else:
            v = self._command.Eval(context)
        if not np.all(np.isfinite(v)):
            raise ValueError(f"baxter.velocity_command holds a non-finite value {v.tolist()} "
                             f"at t = {context.get_time():.4f} s; it was not integrated. "
                             "Send finite joint velocities (rad/s).")
        q_next = np.clip(q + self._period * v, self._lower, self._upper)
        v_applied = (q_next - q) / self._period
        discrete_state.get_mutable_vector(self._state).set_value(
            np.concatenate([q_next, v_applied]))

    def _calc_position(self, context, output):
        output.SetFromVector(context.get_discrete_state(self._state).get_value()[:self._n])

    def set_positions(self, context, q) -> None:
        q = np.asarray(q, float)
        if q.shape != (self._n,) or not np.all(np.isfinite(q)):
            raise ValueError(f"commanded positions must be {self._n} finite values, got {q}.")
        q = np.clip(q, self._lower, self._upper)
        context.get_mutable_discrete_state(self._state).set_value(
            np.concatenate([q, np.zeros(self._n)]))


def test_drake_integrator_matches_the_python_reference(sim_config):
    """The C++ VelocityCommandIntegrator gives the Python reference's position commands
    bit for bit along a scripted command that also drives joints into their limits; the
    PD desired velocity (and so the measured joints) agree to rounding."""
    from sepn_drake.sim.station import VelocityCommandIntegrator

    station = make_station(sim_config)
    lower, upper = joint_limits(station)
    period = sim_config.arm.command_period
    outputs = []
    for cls in (LeafVelocityCommandIntegrator, VelocityCommandIntegrator):
        system = cls(lower, upper, period)
        simulator = Simulator(system)
        context = simulator.get_mutable_context()
        system.set_positions(context, sim_config.arm.initial_positions)
        rows = []
        for i in range(40):
            t = i / 30
            v = 0.8 * np.sin(np.arange(1, 8) * 0.7 * t + np.arange(7)) + (3.0 if i > 20 else 0)
            system.get_input_port().FixValue(context, v)
            simulator.AdvanceTo((i + 1) / 30)
            rows.append(np.concatenate([system.GetOutputPort(p).Eval(context)
                                        for p in ("position_commanded", "desired_state")]))
        outputs.append(np.array(rows))
    python, drake = outputs
    assert np.any(drake[:, :7] == upper)  # some joints reached their limit
    np.testing.assert_array_equal(drake[:, :14], python[:, :14])
    np.testing.assert_allclose(drake[:, 14:], python[:, 14:], rtol=1e-12, atol=1e-12)

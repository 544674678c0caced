"""mock_hardware's parameters, and the simulated walker, user force and faults they build (sim/)."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from walkassist_ros.can.protocol import DEVICES
from walkassist_ros.control.errors import ParameterError
from walkassist_ros.control.params import Config
from walkassist_ros.control.path import Pose2D
from walkassist_ros.control.safety import SafetyGovernor
from walkassist_ros.control.terrain import terrain_from_config
from walkassist_ros.nodes import topics
from walkassist_ros.nodes.bus_params import bus_param_specs
from walkassist_ros.nodes.cia402_drive import drive_emulation_specs
from walkassist_ros.nodes.params import ParamSpec, config_from_values
from walkassist_ros.sim.bus_faults import CAN_FAULTS
from walkassist_ros.sim.devices import STREAMS, Sample
from walkassist_ros.sim.faults import DelayLine, Dropout, NaNValues, StreamFaults, StuckEncoder, Window
from walkassist_ros.sim.plant_params import PLANT_PARAMS, plant_from_values
from walkassist_ros.sim.user import UserForce
from walkassist_ros.sim.walker import SimulatedWalker

__all__ = ['INTERFACES', 'build_faults', 'build_user', 'build_walker', 'fault_window', 'mock_cross_check',
           'mock_param_specs', 'plant_param_specs']

#: The mock's interfaces.
INTERFACES = ('topics', 'devices', 'bus', 'cia402')
#: The encoders a stuck-encoder fault acts on (parameter faults.stuck_encoder.wheel).
_STUCK_WHEELS = ('wheel_right', 'wheel_left', 'both')


def plant_param_specs() -> list[ParamSpec]:
    """The plant's own parameters (``plant.*``, read-only) and the user's (``user.*``): sim/plant_params.py."""
    return [ParamSpec(p.name, p.default, p.description, p.unit, p.low, p.high, p.choices,
                      read_only=p.name.startswith('plant.')) for p in PLANT_PARAMS]


def _topic_choice(name: str) -> ParamSpec:
    return ParamSpec(f'faults.{name}.topic', '', f'stream of the {name} fault ("": off)', '',
                     choices=('', *STREAMS))


def _window_specs(name: str) -> list[ParamSpec]:
    return [ParamSpec(f'faults.{name}.start', 0.0, f'walk time at which the {name} fault starts', 's', 0.0, 1e9),
            ParamSpec(f'faults.{name}.duration', 0.0, f'how long the {name} fault lasts (0: never acts)', 's',
                      0.0, 1e9)]


def mock_param_specs() -> list[ParamSpec]:
    """The mock's own parameters (the library Config's come from ``params.config_param_specs``)."""
    return [
        ParamSpec('rate', 200.0, 'tick rate: wheel_states, user_force and imu per second', 'Hz', 200.0, 10000.0,
                  read_only=True),
        ParamSpec('interface', 'topics', 'topics: publish the sensor topics, take wheel_torque_cmd; devices: '
                  'serve in-process sources to the driver and sensor nodes; bus: answer on the CAN bus (bus.*) '
                  'as the drives and sensors do; cia402: the same with CANopen CiA 402 drives (drives.*)', '',
                  choices=INTERFACES, read_only=True),
        *bus_param_specs('virtual', 'walker'),
        *drive_emulation_specs(),
        ParamSpec('drives.rated_torque', 100, "interface cia402: the emulated drives' motor rated torque 0x6076",
                  'mN m', 1, 2 ** 31, read_only=True),
        ParamSpec('use_sim_clock', True, 'own the time: publish /clock and tick as fast as possible (or at '
                  'real-time pace); false: tick at wall-clock pace and stamp with the node clock',
                  read_only=True),
        ParamSpec('real_time', False, 'with use_sim_clock, tick at wall-clock pace', read_only=True),
        ParamSpec('lock_step', True, 'with use_sim_clock and interface topics, wait after each wheel state '
                  'for the torque command stamped like it', read_only=True),
        ParamSpec('lock_step_timeout', 1.0, 'longest wall-clock wait for the answering command', 's', 1e-3, 600.0),
        ParamSpec('start_time', 1.0, 'sim time of the walk start (not 0: a zero stamp reads as unset; a '
                  'multiple of guidance.period keeps the guidance steps where walkassist sim has them)', 's',
                  1e-3, 1e9, read_only=True),
        ParamSpec('start.x', 0.0, 'start position x (default: the s_shape scenario)', 'm', -1e4, 1e4,
                  read_only=True),
        ParamSpec('start.y', 0.0, 'start position y', 'm', -1e4, 1e4, read_only=True),
        ParamSpec('start.theta', math.pi / 2, 'start heading', 'rad', -2 * math.pi, 2 * math.pi, read_only=True),
        ParamSpec('step', 1e-3, 'integrator step (RK4) of the plant', 's', 1e-5, 5e-3, read_only=True),
        ParamSpec('command_timeout', 0.1, 'drive watchdog: no valid command for this long (walk time) gives '
                  'zero torque and the holding brake', 's', 1e-3, 10.0),
        ParamSpec('brake_gain', 50.0, 'holding brake as a friction brake while it stops the walker: '
                  'tau = -brake_gain w, clipped to guidance.torque_limit', 'N m s/rad', 1e-3, 1000.0,
                  read_only=True),
        ParamSpec('autostart', True, 'start ticking at once; false: publish nothing until start() is called or '
                  'the parameter is set to true (setting it false later has no effect)'),
        ParamSpec('history', False, 'keep the time series of the true state (SimulatedWalker.history)',
                  read_only=True),
        ParamSpec('ground_truth', False, 'publish the true pose and speeds on ground_truth (nav_msgs/Odometry, '
                  'every 5th tick)', read_only=True),
        ParamSpec('max_clock_jump', 1.0, 'without use_sim_clock: a node-clock step beyond this (or backwards) is '
                  'not integrated, sim time is re-based onto the clock', 's', 0.01, 60.0, read_only=True),
        *plant_param_specs(),
        ParamSpec('sensors.encoder_counts', 0, 'encoder counts per wheel revolution (0: ideal)', '', 0, 10**9,
                  read_only=True),
        ParamSpec('sensors.force_noise', 0.0, 'force sensor noise, a fraction of F drawn each reading', '',
                  0.0, 0.99, read_only=True),
        ParamSpec('sensors.accel_noise', 0.0, 'accelerometer white noise per axis', 'm/s^2', 0.0, 100.0,
                  read_only=True),
        ParamSpec('sensors.gyro_noise', 0.0, 'yaw-rate gyro white noise per reading (each axis)', 'rad/s', 0.0, 10.0,
                  read_only=True),
        ParamSpec('sensors.gyro_bias', 0.0, 'yaw-rate gyro bias', 'rad/s', -1.0, 1.0, read_only=True),
        ParamSpec('sensors.seed', 0, 'seed of the sensor noise and of the reordering', '', 0, 2**31 - 1,
                  read_only=True),
        _topic_choice('dropout'), *_window_specs('dropout'),
        _topic_choice('nan'), *_window_specs('nan'),
        ParamSpec('faults.stuck_encoder.wheel', '', 'wheel whose encoder sticks ("": off)', '',
                  choices=('', *_STUCK_WHEELS)),
        *_window_specs('stuck_encoder'),
        _topic_choice('delay'),
        ParamSpec('faults.delay.delay', 0.0, "delay of the stream's messages", 's', 0.0, 10.0),
        ParamSpec('faults.delay.reorder_probability', 0.0, 'chance that a message swaps with the next one', '',
                  0.0, 1.0),
        *_window_specs('delay'),
        ParamSpec('faults.can.kind', '', 'bus-level fault of the bus interface ("": off): silent, bad_checksum, '
                  "counter_jump, wrong_dlc (the device's frames), fault_bits (its Fault* bits set), bus_off "
                  '(error frames, no frames get through)', '', choices=('', *CAN_FAULTS)),
        ParamSpec('faults.can.device', 'drives', 'device of the bus fault', '', choices=(*DEVICES, 'drives', 'all')),
        *_window_specs('can'),
    ]


def fault_window(values: Mapping[str, Any], name: str, on: bool) -> Window:
    """When fault ``name`` acts (faults.<name>.start, .duration [s] of walk time); never unless ``on``."""
    if not on or values[f'faults.{name}.duration'] <= 0.0:
        return Window()
    return Window(float(values[f'faults.{name}.start']), float(values[f'faults.{name}.duration']))


def build_user(values: Mapping[str, Any]) -> UserForce:
    """The user force model from parameter values (raises ParameterError)."""
    return plant_from_values({k: v for k, v in values.items() if k.startswith('user.')}, Config()).user


def build_faults(values: Mapping[str, Any]) -> tuple[dict[str, StreamFaults[Sample]], tuple[StuckEncoder, ...]]:
    """Per-stream faults and the two encoders' stuck faults from parameter values (raises ParameterError)."""
    faults: dict[str, StreamFaults[Sample]] = {}
    for topic in STREAMS:
        delay_on = values['faults.delay.topic'] == topic
        faults[topic] = StreamFaults(
            Dropout(fault_window(values, 'dropout', values['faults.dropout.topic'] == topic)),
            NaNValues(fault_window(values, 'nan', values['faults.nan.topic'] == topic)),
            DelayLine(values['faults.delay.delay'] if delay_on else 0.0,
                      values['faults.delay.reorder_probability'] if delay_on else 0.0,
                      seed=int(values['sensors.seed']) + 2, window=fault_window(values, 'delay', delay_on)))
    wheel = values['faults.stuck_encoder.wheel']
    stuck = tuple(StuckEncoder(fault_window(values, 'stuck_encoder', wheel in (name, 'both')))
                  for name in topics.WHEEL_NAMES)
    return faults, stuck


def build_walker(values: Mapping[str, Any], start_time: float | None = None,
                 governor: SafetyGovernor | None = None) -> SimulatedWalker:
    """The simulated walker from the mock's parameter values (raises ParameterError with the reason)."""
    config = config_from_values(values)
    plant = plant_from_values(values, config)
    terrain = plant.terrain or terrain_from_config(config.terrain, config.base_dir)
    robot = plant.robot
    # the friction brake must not make the RK4 step unstable: |lambda| h <= 2.5
    stiff = 2.0 * values['brake_gain'] / (robot.mass * robot.wheel_radius ** 2) * values['step']
    if stiff > 2.5:
        msg = (f'brake_gain {values["brake_gain"]} N m s/rad is too stiff for step {values["step"]} s '
               f'(2 K h / (m r^2) = {stiff:.3g} > 2.5)')
        raise ParameterError(msg)
    faults, stuck = build_faults(values)
    return SimulatedWalker(
        config, terrain, Pose2D(values['start.x'], values['start.y'], values['start.theta']), plant.user,
        rate=values['rate'], step=values['step'],
        start_time=values['start_time'] if start_time is None else start_time,
        encoder_counts=int(values['sensors.encoder_counts']), force_noise=values['sensors.force_noise'],
        accel_noise=values['sensors.accel_noise'], seed=int(values['sensors.seed']),
        command_timeout=values['command_timeout'], brake_gain=values['brake_gain'],
        faults=faults, stuck=stuck, history=bool(values['history']), governor=governor,  # type: ignore[arg-type]
        gyro_noise=values['sensors.gyro_noise'], gyro_bias=values['sensors.gyro_bias'], plant_robot=plant.robot)


def mock_cross_check(values: dict[str, Any]) -> str | None:
    """Why the user force or fault parameters in ``values`` do not go together, or None."""
    try:
        build_user(values)
        build_faults(values)
    except ParameterError as err:
        return str(err)
    return None

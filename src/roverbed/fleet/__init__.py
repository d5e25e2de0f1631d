"""The testbed as it runs: base station, rover programs and a simulated room over Zenoh (thesis 3.1.2, 4.2.3).

See :mod:`roverbed.fleet.messages` for the key expressions and schemas,
:mod:`roverbed.fleet.transport` for the network, :mod:`roverbed.fleet.rover`,
:mod:`roverbed.fleet.base` and :mod:`roverbed.fleet.world` for the programs, and
:mod:`roverbed.fleet.safety` for the rover's safety rules.
"""

from .messages import (ACTIONS, MODES, SCHEMA_VERSION, Command, Heartbeat, MessageError, Plan, RoverState,
                       SensorSample, Truth, WheelCommand, decode, encode, key)
from .safety import SafetyConfig, safety_check
from .transport import Bus, TransportConfig

__all__ = ["ACTIONS", "MODES", "SCHEMA_VERSION", "Command", "Heartbeat", "MessageError", "Plan", "RoverState",
           "SensorSample", "Truth", "WheelCommand", "decode", "encode", "key", "SafetyConfig", "safety_check",
           "Bus", "TransportConfig"]

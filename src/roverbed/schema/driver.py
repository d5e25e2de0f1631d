"""The real robot's driver options: what a user may set of the P3-AT driver (``roverbed rover --robot p3at:…``).

Declared once, here; :class:`roverbed.drivers.p3at.P3ATRobot` takes a :class:`P3ATSpec`, and the
``rover`` subcommand's options fill one in.
"""

from __future__ import annotations

from typing import Annotated, Literal

from ..vehicles import P3AT
from ._convert import Spec, field

__all__ = ["P3ATSpec"]


class P3ATSpec(Spec):
    """The P3-AT (or any ARCOS robot) driver's settings."""

    robot_type: Annotated[str, field("robot type (p3at, p3at-sh, p3dx, …) instead of the one the robot "
                                            "names in its SYNC2 reply", max_length=40)] | None = None
    width_m: Annotated[float, field("width turning a wheel-speed difference into RVEL (ΔV / width); the onboard "
                                    "controller's design width by default", unit="m", ge=0.05, le=5.0)] \
        = P3AT.effective_width_m
    drive: Annotated[Literal["vel_rvel", "vel2"], field("VEL + RVEL (1 mm/s and 1 deg/s steps) or VEL2 (each "
                                                        "wheel, in the robot's VEL2 steps of 20 mm/s)")] = "vel_rvel"
    baud: Annotated[int, field("the serial line's baud at connection (ARCOS starts at 9600)", ge=1200,
                               le=115200)] = 9600
    switch_baud: Annotated[int, field("baud to switch to after connecting where the firmware allows "
                                             "(null: the robot type's, 0: stay)", ge=0, le=115200)] | None = None
    trans_accel_mps2: Annotated[float, field("translational acceleration and deceleration set with SETA "
                                                    "(null: the robot type's, else the firmware's)", unit="m/s^2",
                                                    gt=0.0, le=5.0)] | None = None
    rot_accel_degps2: Annotated[float, field("rotational acceleration and deceleration set with SETRA "
                                                    "(null: the robot type's, else the firmware's)", unit="deg/s^2",
                                                    gt=0.0, le=1000.0)] | None = None
    sip_timeout_s: Annotated[float, field("no SIP for this long is a fault", unit="s", gt=0.0, le=10.0)] = 0.5
    pulse_s: Annotated[float, field("keep-alive period (the firmware's watchdog is 2 s)", unit="s", gt=0.0,
                                    le=1.5)] = 0.5
    sync_timeout_s: Annotated[float, field("wait for each SYNC echo before starting again", unit="s", gt=0.0,
                                           le=10.0)] = 1.0
    connect_timeout_s: Annotated[float, field("give up connecting after", unit="s", gt=0.0, le=120.0)] = 15.0

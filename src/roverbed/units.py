"""Units at the user's edge. Inside roverbed everything is SI: metres, seconds, radians."""

import math

ARCSEC = math.pi / (180.0 * 3600.0)
"""One arcsecond in radians."""

DEG = math.pi / 180.0
"""One degree in radians."""

MM = 1e-3
"""One millimetre in metres."""

"""Examples written as a user of roverbed would write them: against its public names only.

Each module here imports nothing private of roverbed (no ``_module``, no ``_name``; a test checks
it), so it is also a template for a vehicle or a control law of your own, named in a mission as
``[vehicle] class = "roverbed.examples.blimp:Blimp"`` (or, for a copy of the file next to the
mission, ``"blimp.py:Blimp"``).

* :mod:`roverbed.examples.blimp` — a blimp (thesis 4.2.3, "other vehicle types"): the vehicle
  :class:`~roverbed.examples.blimp.Blimp` (thrust, first-order drag, altitude) and its control
  law :class:`~roverbed.examples.blimp.BlimpController` (waypoints at a cruise speed, altitude
  hold from the iGPS's 3-D fixes); the mission ``blimp_square`` flies it.
"""

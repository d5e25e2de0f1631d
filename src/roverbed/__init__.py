"""roverbed: an open-source testbed for indoor multi-vehicle experiments.

The data path, one subpackage a stage (see the README for the map):
``igps`` (positioning sensor) → ``estimation`` (Kalman filters) → ``control`` (guidance and
heading control) → ``vehicles`` (rover models); ``sim`` and ``fleet`` compose them, ``analysis``
reads run logs, ``experiments`` reproduces the thesis.
"""

__version__ = "0.1.0"

"""roverbed: an open-source testbed for indoor multi-vehicle experiments.

The data path, one subpackage a stage (see the README for the map):
``igps`` (positioning sensor) → ``estimation`` (Kalman filters) → ``control`` (guidance and
heading control) → ``vehicles`` (rover models); ``sim`` and ``fleet`` compose them, ``analysis``
reads run logs, ``experiments`` reproduces the thesis.
"""

__version__ = "0.1.0"

__all__ = ["Testbed"]


def __getattr__(name):  # roverbed.Testbed without importing the simulator on `import roverbed`
    if name == "Testbed":
        from .testbed import Testbed

        return Testbed
    raise AttributeError(f"module 'roverbed' has no attribute {name!r}")

"""roverbed: an open-source testbed for indoor multi-vehicle experiments.

The data path, one subpackage a stage (see the README for the map):
``igps`` (positioning sensor) → ``estimation`` (Kalman filters) → ``control`` (guidance and
heading control) → ``vehicles`` (rover models); ``sim`` and ``fleet`` compose them, ``analysis``
reads run logs, ``experiments`` reproduces the thesis.
"""

import os as _os

# roverbed's linear algebra is many small matrices (3×3 covariances, 4×4 filters, in batches): a BLAS's
# worker threads only spin beside it — with OpenBLAS's default threads a recorded one-rover run took
# 2.5 times the CPU it needs, and two sweep workers fought over the cores.
# One BLAS thread unless the user's environment says otherwise; it takes effect where roverbed is
# imported before numpy (the command line, its programs and worker processes).
for _var in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    _os.environ.setdefault(_var, "1")

__version__ = "0.1.0"

__all__ = ["Testbed"]


def __getattr__(name):  # roverbed.Testbed without importing the simulator on `import roverbed`
    if name == "Testbed":
        from .testbed import Testbed

        return Testbed
    raise AttributeError(f"module 'roverbed' has no attribute {name!r}")

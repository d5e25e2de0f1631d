"""The BLAS thread count roverbed sets for itself (its package docstring's note): one thread where the
user's environment names none, the user's own value kept."""

import os
import subprocess
import sys

SHOW = "import roverbed.sim, os; print(os.environ['OPENBLAS_NUM_THREADS'], os.environ['MKL_NUM_THREADS'])"


def _run(env):
    return subprocess.run([sys.executable, "-c", SHOW], capture_output=True, text=True, env=env,
                          check=True).stdout.split()


def test_importing_roverbed_gives_blas_one_thread_unless_the_environment_names_a_count():
    env = {k: v for k, v in os.environ.items() if k not in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")}
    assert _run(env) == ["1", "1"]
    assert _run({**env, "OPENBLAS_NUM_THREADS": "3"}) == ["3", "1"]

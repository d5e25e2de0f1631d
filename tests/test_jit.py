"""roverbed._jit.njit: processes that start before the cache is written compile a kernel once
between them — the others wait and load it — and each gets the kernel's right result."""

import subprocess
import sys
import textwrap
import time

KERNEL = textwrap.dedent("""
    import sys, time
    from pathlib import Path
    from roverbed._jit import njit

    @njit(cache=True)
    def series(n):
        s = 0.0
        for k in range(1, n + 1):
            s += 1.0 / (k * k)
        return s

    go = Path(sys.argv[1])
    (go.parent / f"ready{sys.argv[2]}").touch()
    while not go.exists():   # both processes start compiling at the same moment
        time.sleep(0.005)
    value = series(200000)
    st = series.stats
    print(value, sum(st.cache_misses.values()), sum(st.cache_hits.values()))
""")


def test_two_processes_compile_a_fresh_kernel_once_between_them(tmp_path):
    module = tmp_path / "kernel.py"
    module.write_text(KERNEL)
    go = tmp_path / "go"
    procs = [subprocess.Popen([sys.executable, str(module), str(go), str(i)], stdout=subprocess.PIPE, text=True)
             for i in range(2)]
    deadline = time.monotonic() + 60
    while not all((tmp_path / f"ready{i}").exists() for i in range(2)) and time.monotonic() < deadline:
        time.sleep(0.01)   # both have imported numba and wait at the gate
    go.touch()
    out = [p.communicate(timeout=120)[0].split() for p in procs]
    assert all(p.returncode == 0 for p in procs)
    exact = sum(1.0 / (k * k) for k in range(1, 200001))
    for value, _, _ in out:
        assert abs(float(value) - exact) < 1e-12
    misses = sorted(int(m) for _, m, _ in out)
    hits = sorted(int(h) for _, _, h in out)
    assert misses == [0, 1] and hits == [0, 1]   # one compiled it, the other loaded it from the cache

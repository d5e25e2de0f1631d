"""``njit``: numba's, with its on-disk cache, and one compiler at a time across processes.

roverbed's kernels are compiled on their first call and cached beside their sources
(``cache=True``). On a fresh install every process that starts before the cache is written
compiles the same kernels itself: the demo's two workers, the sweep's, the test suite's
workers and the programs they start. Measured on a 2-core machine, a fresh install's demo took
152 s of CPU on two workers against 92 s on one — most of it the same kernels compiled twice,
side by side.

So a process that misses the cache takes a file lock before it compiles, and looks in the cache
again once it holds it: a second process waits for the first one's compile and then loads what
it wrote. The lock is held from the first miss to the end of that compile (the kernels it calls
compile within it), and only on a miss: loading a written cache takes no lock. Where no lock
file can be made, kernels compile as numba alone would.
"""

from __future__ import annotations

import functools
import hashlib
import os
import tempfile
import threading
from pathlib import Path

import numba

__all__ = ["njit"]

_state = threading.local()   # .held: this thread holds the lock; .depth: nested compiles
_lock_file = None            # the open lock file, once made (None: not yet; False: cannot be made)


def _lock_paths() -> list[Path]:
    here = Path(__file__).resolve().parent
    tag = hashlib.sha256(str(here).encode()).hexdigest()[:12]
    return [here / "__pycache__" / "jit.lock",
            Path(tempfile.gettempdir()) / f"roverbed-jit-{os.getuid() if hasattr(os, 'getuid') else 0}-{tag}.lock"]


def _acquire() -> None:
    global _lock_file
    if getattr(_state, "held", False) or _lock_file is False:
        return
    try:
        import fcntl
    except ImportError:   # not POSIX: no lock
        _lock_file = False
        return
    if _lock_file is None:
        for path in _lock_paths():
            try:
                path.parent.mkdir(parents=True, exist_ok=True)
                _lock_file = open(path, "a+b")  # noqa: SIM115 - held for the process's life
                break
            except OSError:
                continue
        else:
            _lock_file = False
            return
    fcntl.flock(_lock_file.fileno(), fcntl.LOCK_EX)
    _state.held = True


def _release() -> None:
    if getattr(_state, "held", False):
        import fcntl

        fcntl.flock(_lock_file.fileno(), fcntl.LOCK_UN)
        _state.held = False


def _after_fork_in_child() -> None:
    """A forked child opens a lock file of its own: one inherited shares the parent's lock."""
    global _lock_file
    if _lock_file:
        _lock_file.close()
    _lock_file = None
    _state.held = False
    _state.depth = 0


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_after_fork_in_child)


def _serialised(dispatcher):
    """``dispatcher`` with its cache misses taken under the lock (see the module's docstring)."""
    cache, compile_ = getattr(dispatcher, "_cache", None), getattr(dispatcher, "compile", None)
    if cache is None or compile_ is None:   # NUMBA_DISABLE_JIT: a plain function
        return dispatcher
    load = cache.load_overload

    def load_overload(sig, target_context):
        found = load(sig, target_context)
        if found is None and not getattr(_state, "held", False):
            _acquire()
            found = load(sig, target_context)   # another process may have written it meanwhile
        return found

    @functools.wraps(compile_)
    def compile(sig):
        _state.depth = getattr(_state, "depth", 0) + 1
        try:
            return compile_(sig)
        finally:
            _state.depth -= 1
            if _state.depth == 0:
                _release()

    cache.load_overload = load_overload
    dispatcher.compile = compile
    return dispatcher


def njit(*args, **kwargs):
    """``numba.njit`` (same arguments, ``cache=True`` given by the caller), its compiles one at a
    time across processes."""
    if args and callable(args[0]) and not kwargs:
        return _serialised(numba.njit(args[0]))
    wrap = numba.njit(*args, **kwargs)
    return lambda f: _serialised(wrap(f))

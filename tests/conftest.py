"""Test-session set-up: XLA's persistent compilation cache in a fresh folder for this run only.

Many tests compile the same programs (the MJX episode of a task, the ε-table's attacks) under new
``jax.jit`` wrappers; with the cache, the second compile of an identical program is a file read.
The folder is new each session and removed at exit, so nothing carries over between runs.
"""

import atexit
import shutil
import tempfile

import jax

_CACHE = tempfile.mkdtemp(prefix="cpjax-test-xla-cache-")
atexit.register(shutil.rmtree, _CACHE, ignore_errors=True)
jax.config.update("jax_compilation_cache_dir", _CACHE)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)

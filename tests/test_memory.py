"""vtol_aero.memory: freed memory is kept for reuse (glibc's malloc thresholds)."""

import os
import platform
import subprocess
import sys

import pytest

# a 40 MB block, written and freed, five times after two warm-up rounds. The operating system's
# count of minor page faults per round says whether its memory was fresh each time: with glibc's
# defaults a block above its mmap threshold (which adapts up to 32 MB) is a new mapping at every
# malloc, about 10 240 faulting pages; kept in the heap, the same pages serve every round. XLA's
# buffers for one compiled call are such blocks (a PIML-A training step on the trim data: about
# 40 MB, 10 300 faults a step before)
PROBE = """
import ctypes, resource
import vtol_aero
from vtol_aero.memory import keep_freed_memory
libc = ctypes.CDLL("libc.so.6")
libc.malloc.restype = ctypes.c_void_p
libc.malloc.argtypes = [ctypes.c_size_t]
libc.free.argtypes = [ctypes.c_void_p]
libc.memset.argtypes = [ctypes.c_void_p, ctypes.c_int, ctypes.c_size_t]
size = 40 * 1024 ** 2
def round_():
    p = libc.malloc(size)
    libc.memset(p, 1, size)
    libc.free(p)
round_(); round_()
f0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(5):
    round_()
print(keep_freed_memory(), (resource.getrusage(resource.RUSAGE_SELF).ru_minflt - f0) / 5)
"""


def _probe(env_extra):
    env = {k: v for k, v in os.environ.items()
           if k not in ("VTOL_AERO_MALLOC", "MALLOC_MMAP_THRESHOLD_", "MALLOC_TRIM_THRESHOLD_")}
    env.update(env_extra)
    r = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True, env=env,
                       timeout=120)
    assert r.returncode == 0, r.stderr
    used, faults = r.stdout.split()
    return used == "True", float(faults)


@pytest.mark.skipif(platform.system() != "Linux" or platform.libc_ver()[0] != "glibc",
                    reason="glibc's malloc only")
def test_freed_memory_is_reused_unless_the_user_says_otherwise():
    on, faults_on = _probe({})
    off, faults_off = _probe({"VTOL_AERO_MALLOC": "off"})
    theirs, _ = _probe({"MALLOC_TRIM_THRESHOLD_": "1000000"})  # the user's own setting stands
    assert on and not off and not theirs
    assert faults_off > 8000  # 10 240 pages of 4 kB: every round fresh
    assert faults_on < 100

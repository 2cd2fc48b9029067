"""The one place the JIT flags are set.

``cache=True`` pays the compile time once per machine; ``fastmath`` stays off so the kernels agree
with the NumPy oracle to round-off. ``NUMBA_DISABLE_JIT=1`` turns every kernel back into plain Python
(slow, but readable, debuggable and covered by the same tests).
"""
from numba import njit

JIT_OPTIONS = {"cache": True, "fastmath": False, "nogil": True, "error_model": "numpy", "boundscheck": False}


def kernel(fn):
    """Compile ``fn`` as a numba kernel (arrays and scalars in, no Python objects)."""
    return njit(**JIT_OPTIONS)(fn)

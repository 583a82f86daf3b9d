"""How the kernel's numba functions are compiled: one decorator for all of them.

``error_model="numpy"``: a float division by zero gives inf or nan, as in NumPy, instead of
raising ZeroDivisionError. Every divisor in the kernel is guarded (a zero one is tested before
the division), so the results are the same to the bit; what changes is that numba no longer
emits a test and an exception path at each division, which ran the reference scene's kernel
2-5 % faster (`peen-doe bench --only scene`). ``cache=True``: compiled once per machine, into
numba's on-disk cache beside the sources.

``njit_borrowing``: the same, without numba's reference counts (``_nrt=False``), for the
kernel's functions that only read and write the arrays they are given and allocate none. numba
counts a reference to every array argument on entry and releases it on exit, an atomic add and
a call each: 73,000 calls in a 2D reference scene (9,000 are left). The caller holds
the arrays for the whole call, so the callee can borrow them; numba refuses to compile an
allocation in such a function, so a change that needs one fails loudly, at compile time.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import partial
from types import FunctionType

import numba
from numba.core.dispatcher import Dispatcher

# @njit, or @njit(inline="always") where a call would cost at run time (see kernel.py)
njit = partial(numba.njit, cache=True, error_model="numpy")
njit_borrowing = partial(njit, _nrt=False)


def in_python(function: Dispatcher) -> Callable:
    """A numba function's own Python code, calling its numba callees' Python code in turn: for
    a scalar evaluated outside the kernel (the step rule's drag time), so that a process which
    runs no kernel (the study's parent) never compiles or loads one: 0.7 s of the main job's
    serial start when numba's cache is empty, 0.35 s when it is not."""
    if not isinstance(function, Dispatcher):  # NUMBA_DISABLE_JIT: already Python
        return function
    code = function.py_func
    names = {name: in_python(value) for name, value in code.__globals__.items()
             if name in code.__code__.co_names and isinstance(value, Dispatcher)}
    return FunctionType(code.__code__, {**code.__globals__, **names}, code.__name__,
                        code.__defaults__, code.__closure__)

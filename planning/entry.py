"""Calling a compiled kernel without numba's per-call dispatch.

A call through a numba dispatcher first types every argument to pick the compiled specialisation:
about 1-2 µs an argument, and 25 µs for a model's 20-field parameter tuple (measured here, numba
0.68: `planning.models.active_search.ActiveSearch.filter_targets` took 38 µs a call through the
dispatcher, 11 µs through its entry point). The kernels run once per real step (the particle
filter, the tree's re-rooting) cost mostly that. `entry_point` resolves the specialisation once,
for argument types that stay fixed for the caller's lifetime (its arrays and its parameter
tuple), and returns the compiled function itself: the same machine code, so the same results.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from numba import typeof


def entry_point(dispatcher: Any, *args: Any) -> Callable[..., Any]:
    """The compiled function of `dispatcher` for the types of `args` (compiled, or loaded from
    numba's cache, if needed). Call it only with arguments of those same types."""
    return dispatcher.compile(tuple(typeof(a) for a in args))


def array_kind(a: Any) -> tuple:
    """What numba's type of array `a` depends on (dtype, dimensions, layout, flags), cheaply:
    ``numba.typeof`` from Python costs ~50 µs, this under 1 µs; an entry point is valid for
    arrays of one kind."""
    f = a.flags
    return a.dtype, a.ndim, f.c_contiguous, f.f_contiguous, f.writeable, f.aligned

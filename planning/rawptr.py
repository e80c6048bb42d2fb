"""Raw-pointer views of numpy arrays for the compiled models.

Why: numba reference-counts every array it takes out of a tuple (an atomic increment and
decrement through a non-inlined runtime call), and a model's ``step`` reads several arrays per
call. Measured here (numba 0.68): a step reading three arrays from a NamedTuple costs 65 ns, the
same step through raw pointers 2 ns; for RockSample that was the difference between 30 000 and
several hundred thousand simulations per second. So a model's compiled tuple (`params`) holds
only scalars, arrays as their addresses, and the compiled code indexes them through the typed
pointers made here: read ``i64p(m.rock_x)[i]``, write ``store(i64p(m.count), i, v)``. The Python model object owns the arrays (see
`planning.models.base.Model`) and never reallocates them, so the addresses stay valid while it
lives; nothing checks bounds, so the model code must index within the sizes it allocated.
"""

from __future__ import annotations

import numpy as np
from numba import types
from numba.extending import intrinsic


def address(arr: np.ndarray) -> int:
    """The data address of a C-contiguous array (the caller keeps `arr` alive)."""
    if not arr.flags.c_contiguous:
        raise ValueError("raw-pointer views need C-contiguous arrays")
    return int(arr.ctypes.data)


def _pointer_intrinsic(dtype):
    ptr_type = types.CPointer(dtype)

    @intrinsic
    def view(typingctx, addr):
        if not isinstance(addr, types.Integer):
            return None
        sig = ptr_type(addr)

        def codegen(context, builder, signature, args):
            return builder.inttoptr(args[0], context.get_value_type(ptr_type))

        return sig, codegen

    return view


#: typed pointer from an address: ``i64p(addr)[i]`` reads, ``store(i64p(addr), i, v)`` writes
i64p = _pointer_intrinsic(types.int64)
i32p = _pointer_intrinsic(types.int32)
f64p = _pointer_intrinsic(types.float64)
u8p = _pointer_intrinsic(types.uint8)
u64p = _pointer_intrinsic(types.uint64)


@intrinsic
def store(typingctx, ptr, index, value):
    """``ptr[index] = value`` as a call.

    Always write through `store`, never ``ptr[index] = v``: when numba inlines a model method at
    the IR level (``inline="always"``), its dead-code pass treats a setitem on a pointer that came
    from a call as a write to a temporary and drops it (seen with numba 0.68: the writes of an
    inlined ``step`` vanished). A call is never dropped.
    """
    if not isinstance(ptr, types.CPointer) or not isinstance(index, types.Integer):
        return None
    sig = types.void(ptr, index, value)

    def codegen(context, builder, signature, args):
        p, i, v = args
        v = context.cast(builder, v, signature.args[2], ptr.dtype)
        builder.store(v, builder.gep(p, [i]))
        return context.get_dummy_value()

    return sig, codegen

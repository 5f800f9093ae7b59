"""Loads and stores of an int64 array's element that order the memory around them, for two
threads that hand work to each other inside compiled code (teleop/runners/inprocess.py: each site
of a run in a thread of its own).

    store_release(a, i, v)   a[i] = v, after every store before it is visible to other threads
    load_acquire(a, i)       a[i], before every load after it

A thread writes its data, then its progress with store_release; the other reads the progress with
load_acquire, then the data, and finds it written (C11's release and acquire orderings, LLVM's
`store atomic ... release` and `load atomic ... acquire`). A plain load in a waiting loop may be
hoisted out of the loop by the compiler, and plain stores may be reordered: neither happens to
these. On x86-64 both are plain moves that the compiler keeps in place. Where the kernels run as
Python (NUMBA_DISABLE_JIT), they are the plain index, which the GIL orders.
"""

from teleop.kernels.jit import Intrinsic


def _read(a, i):
    return a[i]


def _write(a, i, v):
    a[i] = v


def _element_pointer(context, builder, array_type, array, index):
    from numba.core import cgutils

    ary = context.make_array(array_type)(context, builder, array)
    return cgutils.get_item_pointer(context, builder, array_type, ary, [index], wraparound=False)


@Intrinsic.of(_read)
def load_acquire():
    from numba import types
    from numba.extending import intrinsic

    @intrinsic
    def load_acquire(typingctx, a, i):
        if not (isinstance(a, types.Array) and a.dtype == types.int64 and a.ndim == 1 and a.aligned
                and isinstance(i, types.Integer)):
            return None
        sig = types.int64(a, i)

        def codegen(context, builder, sig, args):
            ptr = _element_pointer(context, builder, sig.args[0], args[0], args[1])
            return builder.load_atomic(ptr, ordering="acquire", align=8)

        return sig, codegen

    return load_acquire


@Intrinsic.of(_write)
def store_release():
    from numba import types
    from numba.extending import intrinsic

    @intrinsic
    def store_release(typingctx, a, i, v):
        if not (isinstance(a, types.Array) and a.dtype == types.int64 and a.ndim == 1 and a.aligned and a.mutable
                and isinstance(i, types.Integer) and isinstance(v, types.Integer)):
            return None
        sig = types.none(a, i, v)

        def codegen(context, builder, sig, args):
            ptr = _element_pointer(context, builder, sig.args[0], args[0], args[1])
            value = context.cast(builder, args[2], sig.args[2], types.int64)
            builder.store_atomic(value, ptr, ordering="release", align=8)
            return context.get_dummy_value()

        return sig, codegen

    return store_release

"""Array views for compiled hot loops that cost no reference counting.

A numba view (``a[i]``, ``a[2:5]``, ``a.reshape(...)``) holds a reference to its parent's
memory: making one is an atomic increment, dropping it an atomic decrement.  The assembly
loops made about 20 such views per quadrature point (the rows of the tabulated basis and
geometry, the kernels' scratch), and on the active cube the atomics took a quarter of the
Jacobian's element computation (measured with ``perf``).  The views made
here carry no reference (a null meminfo, as numba's ``carray`` does): they are valid while
their parent array is, which in a loop that owns or receives the parent is always the case.
Never return them or store them past the parent's lifetime.  No bounds checks.
"""

import numba

try:  # numba's extension internals (a plain-numba fallback below if they move)
    from numba.core import cgutils, types
    from numba.core.imputils import impl_ret_untracked
    from numba.extending import intrinsic
    from numba.np.arrayobj import make_array, populate_array
except ImportError:  # pragma: no cover
    intrinsic = None


def _scratch_view(typingctx, buf, start, shape):
    """buf[start:start + prod(shape)] as a C-contiguous array of ``shape`` (a tuple of
    ints), sharing buf's memory: the kernels' views into their ``work`` scratch.  numba's
    ``reshape`` also validates its argument at run time, at every call; this view is
    free."""
    if not (isinstance(buf, types.Array) and buf.ndim == 1 and buf.layout == "C"
            and isinstance(start, types.Integer) and isinstance(shape, types.UniTuple)
            and isinstance(shape.dtype, types.Integer)):
        return None
    ndim = shape.count
    view_type = buf.copy(ndim=ndim, layout="C")

    def codegen(context, builder, sig, args):
        src = make_array(sig.args[0])(context, builder, value=args[0])
        dims = [context.cast(builder, d, sig.args[2].dtype, types.intp)
                for d in cgutils.unpack_tuple(builder, args[2], ndim)]
        itemsize = context.get_constant(
            types.intp, context.get_abi_sizeof(context.get_data_type(buf.dtype)))
        strides = [None] * ndim
        stride = itemsize
        for d in range(ndim - 1, -1, -1):
            strides[d] = stride
            stride = builder.mul(stride, dims[d])
        offset = context.cast(builder, args[1], sig.args[1], types.intp)
        view = make_array(view_type)(context, builder)
        populate_array(view, data=builder.gep(src.data, [offset]), shape=dims, strides=strides,
                       itemsize=itemsize, meminfo=None, parent=None)
        return impl_ret_untracked(context, builder, view_type, view._getvalue())

    return view_type(buf, start, shape), codegen


def _indexed_view(arr, indices):
    """(type, codegen) of arr[indices...] (integers in range, not negative; none: the whole
    array) as a view without the reference."""
    if not (isinstance(arr, types.Array) and arr.ndim > len(indices)
            and all(isinstance(i, types.Integer) for i in indices)):
        return None
    ndim = arr.ndim - len(indices)
    layout = arr.layout if not indices else "C" if arr.layout == "C" else "A"
    view_type = arr.copy(ndim=ndim, layout=layout)

    def codegen(context, builder, sig, args):
        src = make_array(sig.args[0])(context, builder, value=args[0])
        shape = cgutils.unpack_tuple(builder, src.shape, arr.ndim)
        strides = cgutils.unpack_tuple(builder, src.strides, arr.ndim)
        inds = [context.cast(builder, v, t, types.intp) for v, t in zip(args[1:], sig.args[1:])]
        zero = context.get_constant(types.intp, 0)
        data = cgutils.get_item_pointer2(context, builder, src.data, shape, strides,
                                         arr.layout, inds + [zero] * ndim)
        view = make_array(view_type)(context, builder)
        populate_array(view, data=data, shape=shape[len(inds):], strides=strides[len(inds):],
                       itemsize=src.itemsize, meminfo=None, parent=None)
        return impl_ret_untracked(context, builder, view_type, view._getvalue())

    return view_type(arr, *indices), codegen


def _row(typingctx, arr, index):
    """arr[index] for an array of 2 or more dimensions: the same view as numba's indexing,
    without the reference."""
    return _indexed_view(arr, (index,))


def _row2(typingctx, arr, i, j):
    """arr[i, j] for an array of 3 or more dimensions, likewise."""
    return _indexed_view(arr, (i, j))


def _unowned(typingctx, arr):
    """The array ``arr`` without its reference: for the arguments of a pointwise kernel that
    numba inlines into a loop, which it would otherwise increment and decrement at every
    quadrature point (call it inside the loop that uses ``arr``, so ``arr`` stays alive)."""
    return _indexed_view(arr, ())


if intrinsic is not None:
    scratch_view = intrinsic(_scratch_view)
    row = intrinsic(_row)
    row2 = intrinsic(_row2)
    unowned = intrinsic(_unowned)
else:  # pragma: no cover
    @numba.njit(cache=True, inline="always")
    def scratch_view(buf, start, shape):
        size = 1
        for d in shape:
            size *= d
        return buf[start:start + size].reshape(shape)

    @numba.njit(cache=True, inline="always")
    def row(arr, index):
        return arr[index]

    @numba.njit(cache=True, inline="always")
    def row2(arr, i, j):
        return arr[i, j]

    @numba.njit(cache=True, inline="always")
    def unowned(arr):
        return arr

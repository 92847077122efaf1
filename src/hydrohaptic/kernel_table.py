"""Cheap dispatch for compiled kernels: fixed arrays passed as one table of addresses.

Calling a numba kernel costs per argument: every array is typed and unboxed on each call
(about 90 ns an array on this machine: a kernel of 25 arrays spends some 2.3 us in its
dispatch alone). Where most of a kernel's arrays are the same objects on every call (a
controller's chain, tables and work arrays, all updated in place), their addresses and
shapes are packed once into two ``int64`` arrays (:class:`ArrayTable`); a small compiled
wrapper rebuilds the arrays from them (``numba.carray`` over the address: :func:`view_f1`
... :func:`view_i2`) and calls the very same compiled kernel, whose arithmetic, and so
every bit of its result, is unchanged.

The table does not own the arrays: it keeps them alive in :attr:`ArrayTable.arrays`, and
its owner must never rebind or resize them (writing into them in place is what they are
for). A copied or unpickled table is rebuilt over the copied arrays. Needs numba
(:data:`AVAILABLE`); without it the owners call their kernels with the arrays themselves.

Example
-------
>>> import numpy as np
>>> t = ArrayTable([np.zeros((2, 3)), np.arange(4)], [np.float64, np.int64], [2, 1])
>>> t.dims.tolist()
[[2, 3, 1], [4, 1, 1]]
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

try:
    import numba

    AVAILABLE = True
except ImportError:  # pragma: no cover - exercised only where numba is missing
    AVAILABLE = False


class ArrayTable:
    """Addresses (``ptrs``) and shapes (``dims``, (k, 3), padded with 1) of ``arrays``.

    Parameters
    ----------
    arrays : sequence of arrays
        C-contiguous arrays of ``dtypes`` and at most 3 dimensions, kept here
        (``arrays``) so that the addresses stay valid.
    dtypes : sequence of numpy scalar types
        ``np.float64`` or ``np.int64`` per array.
    ndims : sequence of int, optional
        The number of dimensions of each array (1 to 3): the view its wrapper takes
        (default: any of 0 to 3).

    Raises
    ------
    ValueError
        If an array is not C-contiguous or not of its dtype and dimensions (its owner
        then calls the kernel with the arrays themselves).
    """

    def __init__(self, arrays: Sequence[NDArray[Any]], dtypes: Sequence[type],
                 ndims: Sequence[int] | None = None) -> None:
        self.arrays = tuple(arrays)
        if not len(dtypes) == len(self.arrays) or (ndims is not None
                                                   and len(ndims) != len(self.arrays)):
            raise ValueError(f"{len(self.arrays)} arrays, {len(dtypes)} dtypes, "
                             f"{'any' if ndims is None else len(ndims)} dimensions")
        self.ptrs = np.zeros(len(self.arrays), dtype=np.int64)
        self.dims = np.ones((len(self.arrays), 3), dtype=np.int64)
        for k, (a, dt) in enumerate(zip(self.arrays, dtypes, strict=True)):
            nd = None if ndims is None else ndims[k]
            if not (isinstance(a, np.ndarray) and a.dtype == dt and a.flags["C_CONTIGUOUS"]
                    and a.ndim <= 3 and (nd is None or (a.ndim == nd and nd >= 1))):
                raise ValueError(f"array {k} of a kernel table must be a C-contiguous "
                                 f"{np.dtype(dt).name} array of "
                                 f"{'<= 3' if nd is None else nd} dimensions, got "
                                 f"{getattr(a, 'dtype', type(a))} {getattr(a, 'shape', '')}")
            self.ptrs[k] = a.ctypes.data
            self.dims[k, : a.ndim] = a.shape
        self._dtypes = tuple(dtypes)
        self._ndims = None if ndims is None else tuple(ndims)

    def __reduce__(self) -> tuple[Any, ...]:
        """A copy or an unpickled table is built again over its arrays, so that its
        addresses are those of the copied arrays (``copy.deepcopy`` and ``pickle`` copy an
        array once: the owner's copied attributes and the copied table's arrays are the
        same objects); never the addresses of the original's."""
        return (ArrayTable, (list(self.arrays), list(self._dtypes), self._ndims))

    def scratch(self) -> ArrayTable:
        """A table over copies of the arrays (to call a kernel without touching them: the
        first call, which loads the compiled code, before a clock starts)."""
        return ArrayTable([a.copy() for a in self.arrays], self._dtypes, self._ndims)



if AVAILABLE:
    from numba import types
    from numba.core import cgutils
    from numba.extending import intrinsic

    def _voidptr_typing(typingctx: Any, address: Any) -> Any:
        """The integer ``address`` as a ``void*`` (for ``numba.carray``)."""
        sig = types.voidptr(address)

        def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
            return builder.inttoptr(args[0], cgutils.voidptr_t)

        return sig, codegen

    _voidptr: Any = intrinsic(_voidptr_typing)

    # array k of a table, rebuilt from its address and shape (float64 or int64, 1 to 3
    # dimensions); inlined into the wrappers that call a kernel with them (here and in
    # hydrohaptic.sim.step_kernel, hydrohaptic.sim.run)
    @numba.njit(cache=True, inline="always")
    def view_f1(ptrs: Any, dims: Any, k: int) -> Any:
        """Array ``k`` of a table: float64, 1-D."""
        return numba.carray(_voidptr(ptrs[k]), (dims[k, 0],), np.float64)

    @numba.njit(cache=True, inline="always")
    def view_f2(ptrs: Any, dims: Any, k: int) -> Any:
        """Array ``k`` of a table: float64, 2-D."""
        return numba.carray(_voidptr(ptrs[k]), (dims[k, 0], dims[k, 1]), np.float64)

    @numba.njit(cache=True, inline="always")
    def view_f3(ptrs: Any, dims: Any, k: int) -> Any:
        """Array ``k`` of a table: float64, 3-D."""
        return numba.carray(_voidptr(ptrs[k]), (dims[k, 0], dims[k, 1], dims[k, 2]),
                            np.float64)

    @numba.njit(cache=True, inline="always")
    def view_i1(ptrs: Any, dims: Any, k: int) -> Any:
        """Array ``k`` of a table: int64, 1-D."""
        return numba.carray(_voidptr(ptrs[k]), (dims[k, 0],), np.int64)

    @numba.njit(cache=True, inline="always")
    def view_i2(ptrs: Any, dims: Any, k: int) -> Any:
        """Array ``k`` of a table: int64, 2-D."""
        return numba.carray(_voidptr(ptrs[k]), (dims[k, 0], dims[k, 1]), np.int64)

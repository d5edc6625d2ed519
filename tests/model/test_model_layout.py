"""The streaming model's buffers (``nmbc.model._layout``): one definition, read by name.

References: the allocation itself (every block a view of the stepper's two arrays, together
tiling them after the header without overlap), the compiled kernels' unpacking (the same
addresses and shapes as the Python views), and the model's own packed parameters.
"""

from __future__ import annotations

from pathlib import Path

import numba
import numpy as np
import pytest
from test_model_emgdriven import _lowerleg_model

from nmbc.model import _layout as layout
from nmbc.muscle import MuscleTendonOptions


@numba.njit
def _compiled_addresses(fb, ib):
    b = layout.unpack(fb, ib)
    return (b.inv_mvc.ctypes.data, b.weights.ctypes.data, b.params.ctypes.data,
            b.torques.ctypes.data, b.moment_arms.ctypes.data, b.floor.ctypes.data,
            b.dof_mask.ctypes.data, b.clip.ctypes.data,
            b.moment_arms.shape, b.dof_mask.shape)  # fmt: skip


def _stepper():
    return _lowerleg_model(MuscleTendonOptions(tendon="elastic")).stepper(min_dt=0.01)


def _span(block: np.ndarray, base: np.ndarray) -> tuple[int, int]:
    start = (block.ctypes.data - base.ctypes.data) // base.itemsize
    return start, start + block.size


def test_blocks_tile_the_two_buffers() -> None:
    st = _stepper()
    buf = layout.views(st._F, st._I)
    spans = {"f": [], "i": []}
    for name in layout.ModelBuffers._fields[1:]:
        block = getattr(buf, name)
        which, base = ("f", st._F) if block.dtype == np.float64 else ("i", st._I)
        assert np.shares_memory(block, base), name
        spans[which].append(_span(block, base))
    header = len(layout.SIZES.names) + len(layout.ModelBuffers._fields) - 1
    for which, base, start in (("f", st._F, 0), ("i", st._I, header)):
        for lo, hi in spans[which]:  # in field order, back to back
            assert lo == start
            start = hi
        assert start == base.size
    sizes = buf.sizes.view(layout.SIZES)[0]
    assert sizes["muscles"] == len(st.model.muscle_names)
    assert sizes["dofs"] == buf.torques.size == len(st.dof_names)


def test_compiled_unpacking_sees_the_python_views() -> None:
    st = _stepper()
    buf = layout.views(st._F, st._I)
    got = _compiled_addresses(st._F, st._I)
    want = tuple(getattr(buf, n).ctypes.data for n in
                 ("inv_mvc", "weights", "params", "torques", "moment_arms", "floor", "dof_mask",
                  "clip"))  # fmt: skip
    assert got[:8] == want
    assert got[8:] == (buf.moment_arms.shape, buf.dof_mask.shape)


def test_blocks_hold_the_models_own_arrays_and_the_frame_writes_torques_by_name() -> None:
    st = _stepper()
    P, opts, sets, (bx, cf, _) = st.model._packed()
    buf = layout.views(st._F, st._I)
    np.testing.assert_array_equal(buf.params, P)
    np.testing.assert_array_equal(buf.options, opts)
    np.testing.assert_array_equal(buf.settings, sets)
    np.testing.assert_array_equal(buf.curve_x, bx)
    np.testing.assert_array_equal(buf.curve_coeffs, cf)
    np.testing.assert_array_equal(buf.dof_mask, st.model.subject.dof_mask())
    exc = np.full(len(st.channel_names), 0.3)
    q = np.radians(np.full(len(st.coordinate_names), 5.0))
    torques = st.step(exc, q, 0.01)
    np.testing.assert_array_equal(st.compiled_parts()["torques"], torques)
    assert np.shares_memory(st.compiled_parts()["torques"], st._F)


def test_allocate_refuses_another_record() -> None:
    with pytest.raises(TypeError, match="SIZES"):
        layout.allocate(np.zeros((), dtype=[("muscles", np.int64)])[()])


def test_the_layout_is_in_the_kernel_cache_stamp() -> None:
    """The kernels compile ``unpack`` into themselves: an edit of _layout.py must recompile them
    (nmbc._cache hashes the files of KERNEL_FILES into every kernel's cache key)."""
    from nmbc import _cache

    assert Path(layout.__file__).resolve() in _cache.KERNEL_FILES

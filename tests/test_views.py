"""plexem.views: the reference-free views of the compiled loops are the views numba's
indexing gives, and share their parent's memory."""

import numba
import numpy as np
import pytest

from plexem.views import row, row2, unowned


@numba.njit
def _sums_and_write(a, i, j):
    """Sums of row(a, i), row2(a, i, j), unowned(a) against numba's own a[i], a[i, j], a;
    writes -1 through row2 so the caller can check the memory is shared."""
    r = row(a, i)
    r2 = row2(a, i, j)
    u = unowned(a)
    out = np.array([r.sum(), a[i].sum(), r2.sum(), a[i, j].sum(), u.sum(), a.sum(),
                    float(r.shape[0]), float(r2.shape[0])])
    r2[1, 0] = -1.0
    return out


@pytest.mark.parametrize("order", ["C", "F"])
def test_row_views_equal_numba_indexing_and_share_memory(order):
    rng = np.random.default_rng(4)
    a = np.asarray(rng.standard_normal((5, 4, 3, 2)), order=order)
    expect = a.copy()
    s = _sums_and_write(a, 3, 2)
    assert s[0] == pytest.approx(s[1], rel=1e-14) and s[0] == pytest.approx(expect[3].sum())
    assert s[2] == pytest.approx(s[3], rel=1e-14)
    assert s[2] == pytest.approx(expect[3, 2].sum())
    assert s[4] == pytest.approx(s[5], rel=1e-14)
    assert (s[6], s[7]) == (4, 3)
    expect[3, 2, 1, 0] = -1.0
    assert np.array_equal(a, expect)


@numba.njit
def _elementwise(a):
    """Every entry of a 2-D a through row (and a 3-D view of it through row2)."""
    out = np.empty_like(a)
    for i in range(a.shape[0]):
        r = row(a, i)
        for j in range(a.shape[1]):
            out[i, j] = r[j]
    return out


def test_row_of_every_index_and_of_a_readonly_array():
    a = np.arange(24.0).reshape(6, 4)
    assert np.array_equal(_elementwise(a), a)
    a.flags.writeable = False  # numba types it readonly; the view stays readonly
    assert np.array_equal(_elementwise(a), a)
    b = np.arange(24, dtype=np.int32).reshape(4, 6).T  # an F-ordered int array (cell_vertices)
    assert np.array_equal(_elementwise(b), b)

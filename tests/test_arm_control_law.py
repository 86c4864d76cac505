"""arm.control_law: one segment's row of K, against the full matrix product K @ x."""

import math

import numpy as np
import pytest

from arm.control_law import SegmentLaw
from common.errors import ParameterError
from synthesis.structure import row_band


def _random_tridiagonal(n, rng):
    band = np.abs(np.subtract.outer(np.arange(n), np.arange(n))) <= 1
    return np.hstack([rng.normal(size=(n, n)) * band, rng.normal(size=(n, n)) * band])


@pytest.mark.parametrize("n", [4, 7, 40])
def test_rows_reproduce_matrix_product(n):
    rng = np.random.default_rng(n)
    K = _random_tridiagonal(n, rng)
    x = rng.normal(size=2 * n)
    w, v = x[:n], x[n:]
    u = []
    for i in range(1, n + 1):
        k_w, k_v = row_band(K, i)
        law = SegmentLaw(k_w, k_v, i, n)
        left = (w[i - 2], v[i - 2]) if i > 1 else None
        right = (w[i], v[i]) if i < n else None
        c = law.command(w[i - 1], v[i - 1], left, right)
        assert not c.saturated and c.dropped == ()
        u.append(c.u)
    # Same sum up to rounding of a 6-term dot product.
    np.testing.assert_allclose(u, K @ x, rtol=0, atol=1e-13 * np.abs(K).max() * np.abs(x).max())


def test_saturation_clips_and_flags():
    law = SegmentLaw((0.0, -10.0, 0.0), (0.0, -10.0, 0.0), 1, 4, u_max=5.0)
    c = law.command(1.0, 0.0, None, (0.0, 0.0))
    assert c.u == -5.0 and c.u_raw == -10.0 and c.saturated
    c = law.command(0.1, 0.0, None, (0.0, 0.0))
    assert c.u == pytest.approx(-1.0) and not c.saturated


def test_dead_neighbour_terms_are_dropped():
    law = SegmentLaw((1.0, -10.0, 2.0), (0.5, -10.0, 0.25), 2, 4)
    full = law.command(1.0, 1.0, (1.0, 1.0), (1.0, 1.0))
    assert full.u == pytest.approx(1.0 - 10.0 + 2.0 + 0.5 - 10.0 + 0.25)
    no_right = law.command(1.0, 1.0, (1.0, 1.0), None)
    assert no_right.u == pytest.approx(1.0 - 10.0 + 0.5 - 10.0) and no_right.dropped == ("right",)
    assert law.neighbours() == (1, 3)
    # The ends have one neighbour; a missing neighbour there is not a drop.
    end = SegmentLaw((0.0, -1.0, 0.5), (0.0, -1.0, 0.5), 1, 4)
    assert end.neighbours() == (2,)
    assert end.command(1.0, 0.0, None, None).dropped == ("right",)


@pytest.mark.parametrize("bad", [dict(k_w=(1.0, math.nan, 0.0)), dict(k_w=(1.0, 2.0)), dict(u_max=0.0),
                                 dict(u_max=math.nan), dict(index=5)])
def test_rejects_bad_parameters(bad):
    kw = dict(k_w=(0.0, -1.0, 0.0), k_v=(0.0, -1.0, 0.0), index=2, n=4, u_max=1.0)
    kw.update(bad)
    with pytest.raises(ParameterError):
        SegmentLaw(**kw)

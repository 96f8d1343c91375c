"""cycle.polyline_distance measures only the segments that can be nearest: it must equal the
distance to every segment, bit for bit, for points on, near and far from a curve in any dimension."""
import numpy as np
import pytest

from cpgjax import cycle as cyc


def _every_segment(points, curve):
    a, ab = curve, np.roll(curve, -1, axis=0) - curve
    ap = points[:, None] - a[None]
    t = np.clip(np.sum(ap * ab[None], -1) / np.maximum(np.sum(ab * ab, -1), 1e-30)[None], 0.0, 1.0)
    return np.linalg.norm(ap - t[..., None] * ab[None], axis=-1).min(1)


@pytest.mark.parametrize("d", [2, 3, 8])
def test_the_pruned_distance_is_the_distance_to_every_segment(d):
    rng = np.random.default_rng(d)
    for spread in (0.0, 1e-4, 0.01, 0.3, 3.0):
        ph = np.sort(rng.uniform(0, 2 * np.pi, 400))  # uneven segments: short and long ones
        curve = np.stack([rng.uniform(0.1, 3) * np.cos(k * ph + rng.uniform(0, 6)) for k in range(1, d + 1)], 1)
        pts = curve[rng.integers(0, len(curve), 300)] + spread * rng.standard_normal((300, d))
        np.testing.assert_array_equal(cyc.polyline_distance(pts, curve), _every_segment(pts, curve))


def test_a_point_on_a_long_segments_middle_is_at_distance_zero():
    square = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])  # its vertices are all 0.5+ away
    d = cyc.polyline_distance(np.array([[0.5, 0.0], [0.5, 0.5], [2.0, 0.5]]), square)
    np.testing.assert_allclose(d, [0.0, 0.5, 1.0], atol=1e-15)

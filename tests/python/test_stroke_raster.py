"""The stroke rasterizer behind Export Exemplar from Grease Pencil, against closed-form areas and colours."""
import numpy as np

from toonsynth.stroke_raster import Stroke, linear_to_srgb, rasterize_layer


def test_a_line_covers_its_capsule_area_and_nothing_beyond_its_radius():
    r = 5.0
    img = rasterize_layer([Stroke([[20.25, 30.5], [80.25, 36.5]], radii=r, color=[1, 0, 0, 1])], 100, 60)
    a = img[..., 3] / 255.0
    length = np.hypot(60, 6)
    assert abs(a.sum() - (2 * r * length + np.pi * r * r)) < 0.01 * a.sum()  # the capsule's area
    ys, xs = np.mgrid[0:60, 0:100] + 0.5
    t = np.clip(((xs - 20.25) * 60 + (ys - 30.5) * 6) / length ** 2, 0, 1)
    d = np.hypot(xs - 20.25 - 60 * t, ys - 30.5 - 6 * t)
    assert (a[d > r + 0.5] == 0).all() and (a[d < r - 0.5] == 1).all()
    assert (img[a > 0][:, :3] == [255, 0, 0]).all()  # straight colour even at the antialiased edge


def test_a_fill_covers_its_polygon_and_straight_alpha_survives_half_opacity():
    img = rasterize_layer([Stroke([[10, 10], [50, 10], [50, 40], [10, 40]], fill=[0, 0, 1, 0.5])], 64, 48)
    a = img[..., 3] / 255.0
    assert abs(a.sum() / 0.5 - 40 * 30) < 0.03 * 1200
    assert (img[15:35, 15:45] == [0, 0, 255, 128]).all()
    assert (img[:9] == 0).all() and (img[41:] == 0).all()


def test_later_strokes_composite_over_earlier_ones_and_per_point_colours_follow_the_points():
    under = Stroke([[5, 20], [60, 20]], radii=6, color=[0, 1, 0, 1])
    over = Stroke([[30, 5], [30, 35]], radii=3, color=[[1, 0, 0, 0.5], [0, 0, 1, 0.5]])
    img = rasterize_layer([under, over], 64, 40).astype(int)
    # Where the half-transparent line crosses the opaque one: 50 % of its colour over green, alpha 1.
    red_over_green = img[20, 29]
    assert red_over_green[3] == 255 and abs(red_over_green[1] - 128) <= 2 and red_over_green[0] + red_over_green[2] > 120
    assert img[7, 29, 0] > 200 and img[7, 29, 2] == 0      # near its red end ...
    assert img[33, 29, 2] > 200 and img[33, 29, 0] == 0    # ... and its blue end
    assert abs(img[7, 29, 3] - 128) <= 1


def test_linear_to_srgb_matches_the_standard_curve():
    c = linear_to_srgb(np.array([0.0, 0.0031308, 0.18, 1.0, 0.5]))
    np.testing.assert_allclose(c[:4], [0.0, 0.04045, 0.4614, 1.0], atol=2e-4)
    assert c[4] == 0.5  # alpha is kept

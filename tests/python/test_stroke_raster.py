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


def _layers(n):
    rng = np.random.default_rng(1)
    items = []
    for i in range(n):
        c = rng.uniform(10, 50, 2)
        ring = c + np.stack([np.cos(np.arange(12) / 2), np.sin(np.arange(12) / 2)], 1) * 8
        items.append([Stroke(ring, radii=rng.uniform(1, 3, 12), color=[[1, 0, 0, 1]] * 6 + [[0, 0, 1, 0.5]] * 6,
                             fill=[0, 1, 0, 0.7])])
    return items


def test_layers_rasterized_by_child_processes_are_the_ones_this_process_makes(tmp_path):
    from toonsynth.puppet_file import read_rgba
    from toonsynth.stroke_raster import rasterize_files
    layers = _layers(7)
    items = [(str(tmp_path / ("%d.png" % i)), strokes) for i, strokes in enumerate(layers)]
    seen, pids = [], []
    rasterize_files(items, 64, 56, workers=3, on_written=seen.append, on_start=pids.append)
    assert sorted(seen) == sorted(p for p, _ in items) and len(pids) == 3
    for (path, strokes) in items:
        assert np.array_equal(read_rgba(path, "layer"), rasterize_layer(strokes, 64, 56))


def test_cancelled_or_failing_children_raise_and_name_the_file(tmp_path):
    import pytest

    from toonsynth import _native
    from toonsynth.stroke_raster import rasterize_files
    layers = _layers(4)
    cancel = _native.CancelFlag()
    cancel.set()
    seen = []
    with pytest.raises(_native.Cancelled):
        rasterize_files([(str(tmp_path / ("%d.png" % i)), s) for i, s in enumerate(layers)], 64, 56, workers=2,
                        on_written=seen.append, cancel=cancel)
    bad = str(tmp_path / "no folder" / "0.png")
    with pytest.raises(RuntimeError, match="no folder/0.png"):
        rasterize_files([(bad, layers[0])], 64, 56, workers=1)

import numpy as np


def test_motion_transfer_runs_from_the_bundled_core(addon):
    # The pipeline (toonsynth = python/toonsynth) inside Blender, with Blender's own numpy.
    from toonsynth import motion_style
    from toonsynth.canonical import CANONICAL_PARENTS
    rng = np.random.default_rng(0)
    source = np.cumsum(rng.normal(0, 1, (30, len(CANONICAL_PARENTS), 2)), axis=0) + 300
    r = motion_style.transfer_style(source, source + 1.0, source, foot_contacts=False)
    np.testing.assert_array_equal(r["best_source"], np.arange(30))
    np.testing.assert_allclose(r["stylized"], source + 1.0, atol=1e-9)

"""The bpy-free BVH path (bvh_fk.sample_bvh, used by the `toonsynth` command) against the add-on's
Blender path (import, sampling, the same retargeting and camera): the same joints within 1e-3 px."""
import os

import numpy as np
import pytest

from conftest import SHARED_DATA

BVH_DIR = os.path.join(SHARED_DATA, "bvh")
pytestmark = pytest.mark.skipif(not os.path.isdir(BVH_DIR), reason="../shared/data/bvh not present")


@pytest.mark.parametrize("in_place", [True, False])
def test_numpy_and_blender_paths_give_the_same_joints(addon, clean_scene, tmp_path, in_place):
    from toonsynth.blender import headless
    from toonsynth import job_motions
    from toonsynth.job import parse_job
    from toonsynth.skeleton_file import load_skeleton

    def job(cache):
        return parse_job({
            "source": {"bvh": os.path.join(BVH_DIR, "cmu_02_01_walk.bvh")},
            # 30 fps Bandai (resampled between frames, position channels on every joint), ASF names, Xia.
            "targets": [{"bvh": os.path.join(BVH_DIR, n)} for n in
                        ("bandai1_walk_normal_001.bvh", "cmu_142_22_sneaky_walk_loop.bvh", "xia_neutral_01_000.bvh")],
            "exemplar": str(tmp_path / "ex"), "puppet": str(tmp_path / "pu"), "resolution": [1024, 1024],
            "fps": 24, "in_place": in_place, "cache": str(tmp_path / cache),
            "output": {"pattern": str(tmp_path / "out" / "{target}" / "####.png")}}, str(tmp_path / "job.json"))

    blender_job, numpy_job = job("blender"), job("numpy")
    headless.export_motions(blender_job, clean_scene)
    job_motions.export_without_blender(numpy_job)
    for role, _ in job_motions.motion_list(blender_job):
        a = load_skeleton(job_motions.exported_path(blender_job, role))
        b = load_skeleton(job_motions.exported_path(numpy_job, role))
        assert a.joints.shape == b.joints.shape and len(a.joints) > 20, role
        np.testing.assert_allclose(b.source_frames, a.source_frames, err_msg=role)
        err = np.abs(a.joints - b.joints).max(axis=(1, 2))
        if "142_22" in role:
            # Its right forearm passes through gimbal lock (rradius X rotation 89.99 deg at BVH frame 80):
            # Blender's float32 Euler conversion is off there (0.017 px at output frame 16), numpy is exact.
            assert np.sum(err >= 1e-3) <= 2 and err.max() < 0.05, (role, err.max())
            err = np.sort(err)[:-2]
        assert err.max() < 1e-3, (role, err.max())
        assert b.retarget_scale == pytest.approx(a.retarget_scale, rel=1e-5)

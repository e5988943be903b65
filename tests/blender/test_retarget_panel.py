"""The panel shows each target's retargeting onto the source (scale and offset) after an export."""
import bpy
import numpy as np


def test_targets_show_their_retarget_scale_and_offset(addon, clean_scene, tmp_path):
    import addon_utils
    if "toonsynth" not in bpy.context.preferences.addons:
        addon_utils.enable("toonsynth", default_set=True, handle_error=None)
    from toonsynth.blender import bvh_import, panel_job
    from toonsynth import job_motions
    from testdata import bvh_writer
    from toonsynth.skeleton_file import load_skeleton
    src = bvh_import.import_bvh(bvh_writer.write_bvh(str(tmp_path / "walk.bvh"), "walk", frames=96))
    tgt = bvh_import.import_bvh(bvh_writer.write_bvh(str(tmp_path / "run.bvh"), "run", frames=96))
    tgt.scale = (2.5, 2.5, 2.5)  # a target rig 2.5 times the source's size: retargeting undoes it
    bpy.context.view_layer.update()
    s = bpy.context.scene.toonsynth
    s.source_armature, s.source_action = src, src.animation_data.action
    s.resolution_x = s.resolution_y = 256
    bpy.context.view_layer.objects.active = tgt
    assert bpy.ops.toonsynth.target_add() == {"FINISHED"}
    t = s.targets[0]
    assert t.retarget_scale == 0.0  # nothing exported yet: the panel shows no row
    job = panel_job.motions_job(s, str(tmp_path / "out"))
    motions = panel_job.export_job_motions(bpy.context, job)
    skel = load_skeleton(job_motions.exported_path(job, "target " + job["targets"][0]["name"]))
    assert abs(t.retarget_scale - skel.retarget_scale) < 1e-6 and abs(t.retarget_scale - 1 / 2.5) < 0.01
    np.testing.assert_allclose(tuple(t.retarget_offset), skel.retarget_offset, rtol=1e-6, atol=1e-5)
    # The export hands on the skeletons it saved (the preparation reads none back): each as its file.
    assert sorted(motions) == ["source", "target " + job["targets"][0]["name"]]
    for role, kept in motions.items():
        saved = load_skeleton(job_motions.exported_path(job, role))
        for field in ("joints", "world_joints", "projection", "source_frames", "retarget_offset"):
            np.testing.assert_array_equal(getattr(kept, field), getattr(saved, field), err_msg=role + " " + field)
        assert (kept.names, kept.parents, kept.fps, kept.width, kept.height, kept.retarget_scale, kept.in_place) == \
            (saved.names, saved.parents, saved.fps, saved.width, saved.height, saved.retarget_scale, saved.in_place)

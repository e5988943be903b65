"""The headless entry point: `blender -b scene.blend --python addon/blender/headless.py -- run job.json`
imports the job's BVH files, samples and projects them through the scene camera, analyses and
synthesizes, printing Saved: lines."""
import json
import os
import subprocess
import sys

import bpy
import numpy as np
from mathutils import Matrix

from conftest import HEADLESS

SIZE = 128


def _camera_from_projection(scene, P, width, height):
    """An orthographic scene camera whose world -> pixel map is the 3 x 4 matrix P."""
    P = np.asarray(P, np.float64)
    s = np.linalg.norm(P[0, :3])
    right, up = P[0, :3] / s, -P[1, :3] / s
    back = np.cross(right, up)                      # the camera looks along -back
    centre = right * (width / 2 - P[0, 3]) / s + up * (P[1, 3] - height / 2) / s
    cam_data = bpy.data.cameras.new("ToonSynthTestCam")
    cam_data.type = "ORTHO"
    cam_data.ortho_scale = max(width, height) / s
    cam = bpy.data.objects.new("ToonSynthTestCam", cam_data)
    scene.collection.objects.link(cam)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = right, up, back, centre + back * 100
    cam.matrix_world = Matrix(m.tolist())
    scene.camera = cam
    scene.render.resolution_x, scene.render.resolution_y, scene.render.resolution_percentage = width, height, 100
    return cam


def test_headless_run_from_bvh_through_the_scene_camera(tmp_path, clean_scene):
    from toonsynth.demo import write_demo
    from toonsynth.demo.job import make_puppet
    from toonsynth.skeleton_file import load_skeleton

    data = str(tmp_path / "data")
    manifest = write_demo(data, size=SIZE, seed=5, frames=12, workers=1)
    make_puppet(data, str(tmp_path / "puppet"))
    _camera_from_projection(clean_scene, manifest["projection"], SIZE, SIZE)
    blend = str(tmp_path / "scene.blend")
    bpy.ops.wm.save_as_mainfile(filepath=blend)
    job = {
        "source": {"bvh": "data/" + manifest["source"]["bvh"], "skip_tpose": False},
        "targets": [{"bvh": "data/" + manifest["targets"][1]["bvh"], "name": "run", "skip_tpose": False}],
        "exemplar": "data/exemplar/layers", "puppet": "puppet", "camera": "scene", "in_place": False,
        "resolution": [SIZE, SIZE], "fps": manifest["fps"], "frame_range": "1-2",
        "output": {"pattern": "out/{target}/####.png", "preview": False},
    }
    job_path = str(tmp_path / "job.json")
    with open(job_path, "w") as f:
        json.dump(job, f)
    r = subprocess.run([bpy.app.binary_path, "--background", "--factory-startup", blend, "--python-exit-code", "1",
                        "--python", HEADLESS, "--", "run", job_path],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    saved = [ln for ln in r.stdout.splitlines() if ln.startswith("Saved: ")]
    assert sorted(saved) == ["Saved: '%s'" % str(tmp_path / "out" / "run" / ("%04d.png" % f)) for f in (1, 2)]
    # The BVH went through Blender's importer, the sampling and the scene camera, and came out as the
    # 2D motion the exemplar was painted over.
    exported = load_skeleton(str(tmp_path / "cache" / "motions" / "source.npz"))
    painted_over = load_skeleton(os.path.join(data, manifest["source"]["path"]))
    assert exported.joints.shape == painted_over.joints.shape
    assert np.abs(exported.joints - painted_over.joints).max() < 0.01
    assert exported.fps == manifest["fps"]


def test_headless_bad_job_is_one_error_line(tmp_path, addon):
    job_path = str(tmp_path / "job.json")
    with open(job_path, "w") as f:
        json.dump({"source": {"bvh": "missing.bvh"}, "targets": [{"bvh": "missing2.bvh"}],
                   "exemplar": "e", "puppet": "p", "smoothness": 3}, f)
    r = subprocess.run([bpy.app.binary_path, "--background", "--factory-startup", "--python-exit-code", "1",
                        "--python", HEADLESS, "--", "run", job_path],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode != 0
    errors = [ln for ln in r.stderr.splitlines() if ln.startswith("toonsynth: error:")]
    assert len(errors) == 1 and "unknown key 'smoothness'" in errors[0] and job_path in errors[0]
    assert not os.path.exists(tmp_path / "out")

"""The demo generator runs inside Blender (as the add-on package's toonsynth.demo) and writes the same bytes
as Debian's python3 does, one process here against two workers there."""
import os
import subprocess

from conftest import ROOT


def _files(root):
    return sorted(os.path.relpath(os.path.join(d, f), root) for d, _, fs in os.walk(root) for f in fs)


def test_demo_in_blender_matches_system_python(addon, tmp_path):
    from toonsynth.demo import write_demo
    write_demo(str(tmp_path / "blender"), 128, seed=1, frames=8, every=2, workers=1)
    env = dict(os.environ, PYTHONPATH=os.path.join(ROOT, "python"))
    subprocess.run(["/usr/bin/python3", "-m", "toonsynth.demo", str(tmp_path / "python"), "--size", "128",
                    "--seed", "1", "--frames", "8", "--on-twos"], check=True, env=env, capture_output=True)
    files = _files(tmp_path / "blender")
    assert files == _files(tmp_path / "python") and "manifest.json" in files
    for rel in files:
        assert (tmp_path / "blender" / rel).read_bytes() == (tmp_path / "python" / rel).read_bytes(), rel


def test_demo_bvh_imports_and_projects_onto_its_2d_motion(addon, clean_scene, tmp_path):
    """Through the add-on's real BVH path (stock importer, sampling, canonical mapping): the demo's
    walk and run under the manifest's camera give back the demo's 2D joints; the auto side camera
    sees the walk from the right, as the painted character is drawn."""
    import numpy as np
    from toonsynth.blender import bvh_import, export
    from toonsynth.demo import write_demo
    from toonsynth.skeleton_file import load_skeleton
    from toonsynth.blender.projection import Projection
    size = 128
    manifest = write_demo(str(tmp_path), size, seed=0, frames=12, every=6, workers=1)
    camera = Projection(manifest["projection"], size, size, "orthographic")
    for entry in (manifest["source"], manifest["targets"][1]):
        arm = bvh_import.import_bvh(str(tmp_path / entry["bvh"]))
        skel = export.skeleton_2d(arm, fps=24.0, resolution=(size, size), camera=camera, skip_tpose=False)
        expect = load_skeleton(tmp_path / entry["path"]).joints
        assert skel.joints.shape == expect.shape
        assert np.abs(skel.joints - expect).max() < 1e-3
    auto = export.skeleton_2d(arm, fps=24.0, resolution=(size, size))  # the run, auto side camera
    toe, heel = auto.joints[:, 17], auto.joints[:, 16]
    assert (toe[:, 0] > heel[:, 0]).mean() > 0.8  # side="right" camera: it faces +x, as painted

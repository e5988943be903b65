"""The demo generator runs inside Blender (as the add-on's bundled core) and writes the same bytes
as Debian's python3 does, one process here against two workers there."""
import os
import subprocess

from conftest import ROOT


def _files(root):
    return sorted(os.path.relpath(os.path.join(d, f), root) for d, _, fs in os.walk(root) for f in fs)


def test_demo_in_blender_matches_system_python(addon, tmp_path):
    from toonsynth.core.demo import write_demo
    write_demo(str(tmp_path / "blender"), 128, seed=1, frames=8, every=2, workers=1)
    env = dict(os.environ, PYTHONPATH=os.path.join(ROOT, "python"))
    subprocess.run(["/usr/bin/python3", "-m", "toonsynth.demo", str(tmp_path / "python"), "--size", "128",
                    "--seed", "1", "--frames", "8", "--on-twos"], check=True, env=env, capture_output=True)
    files = _files(tmp_path / "blender")
    assert files == _files(tmp_path / "python") and "manifest.json" in files
    for rel in files:
        assert (tmp_path / "blender" / rel).read_bytes() == (tmp_path / "python" / rel).read_bytes(), rel

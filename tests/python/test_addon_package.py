"""The add-on's layout (scripts/assemble_addon, what scripts/package_addon zips and scripts/link_addon
installs): one package toonsynth whose root is the pipeline and whose sub-package blender is addon/blender."""
import ast
import filecmp
import os
import subprocess
import sys

from conftest import ROOT

ASSEMBLE = os.path.join(ROOT, "scripts", "assemble_addon")


def _sources():
    """{path in the add-on: file in the checkout} for every file the add-on must hold."""
    want = {}
    for src, dst in ((os.path.join(ROOT, "python", "toonsynth"), ""), (os.path.join(ROOT, "addon", "blender"), "blender")):
        for folder, dirs, files in os.walk(src):
            dirs[:] = [d for d in dirs if d != "__pycache__"]
            for f in files:
                if not f.endswith(".pyc"):
                    rel = os.path.relpath(os.path.join(folder, f), src)
                    want[os.path.normpath(os.path.join(dst, rel))] = os.path.join(folder, f)
    want["blender_manifest.toml"] = os.path.join(ROOT, "addon", "blender_manifest.toml")
    return want


def _files(package):
    out = {}
    for folder, dirs, files in os.walk(package):
        for f in files + [d for d in dirs if os.path.islink(os.path.join(folder, d))]:
            out[os.path.relpath(os.path.join(folder, f), package)] = os.path.join(folder, f)
    return out


def test_copied_add_on_is_the_pipeline_with_the_blender_part_inside(tmp_path):
    subprocess.run([ASSEMBLE, "--copy", str(tmp_path)], check=True)
    package = tmp_path / "toonsynth"
    got, want = _files(package), _sources()
    assert sorted(got) == sorted(want)
    assert [p for p, f in got.items() if os.path.islink(f)] == []  # real files: a zip holds no links
    assert [p for p in got if not filecmp.cmp(got[p], want[p], shallow=False)] == []
    # bl_info sits at the package root, readable the way Blender lists add-ons (parsed, not imported).
    tree = ast.parse((package / "__init__.py").read_text())
    names = [t.id for node in tree.body if isinstance(node, ast.Assign) for t in node.targets
             if isinstance(t, ast.Name)]
    assert "bl_info" in names
    assert {"register", "unregister"} <= {n.name for n in tree.body if isinstance(n, ast.FunctionDef)}
    assert not (package / "core").exists()


def test_linked_add_on_is_real_folders_of_links_into_the_checkout(tmp_path):
    subprocess.run([ASSEMBLE, "--link", str(tmp_path)], check=True)
    package = tmp_path / "toonsynth"
    got, want = _files(package), _sources()
    assert sorted(got) == sorted(want)
    assert {p: os.path.realpath(f) for p, f in got.items()} == {p: os.path.realpath(f) for p, f in want.items()}
    assert all(os.path.islink(f) for f in got.values())
    assert not os.path.islink(package) and not os.path.islink(package / "blender")
    # Assembling again replaces the folder (a removed source file does not linger).
    (package / "stale.py").write_text("")
    subprocess.run([ASSEMBLE, "--link", str(tmp_path)], check=True)
    assert not (package / "stale.py").exists()
    assert sorted(os.listdir(tmp_path)) == ["toonsynth"]  # no staging folder left behind


def test_assemble_without_a_mode_is_one_usage_line(tmp_path):
    r = subprocess.run([ASSEMBLE, str(tmp_path)], capture_output=True, text=True)
    assert r.returncode == 2 and r.stderr.strip().count("\n") == 0 and "usage" in r.stderr
    assert os.listdir(tmp_path) == []


def test_the_pipeline_imports_as_toonsynth_without_blender():
    """Outside Blender `import toonsynth.job` is the pipeline; the Blender part is not loaded (no bpy)."""
    code = ("import sys, toonsynth, toonsynth.job; "
            "print(toonsynth.job.__name__, 'bpy' in sys.modules, 'toonsynth.blender' in sys.modules, "
            "toonsynth.bl_info['name'])")
    r = subprocess.run([sys.executable, "-c", code], env=dict(os.environ, PYTHONPATH=os.path.join(ROOT, "python")),
                       capture_output=True, text=True, check=True)
    assert r.stdout.split() == ["toonsynth.job", "False", "False", "ToonSynth"]

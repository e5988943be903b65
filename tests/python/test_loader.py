"""The message a user sees when the compiled module is missing or was built for another Python."""
import importlib.util
import os
import shutil
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def _load_package(tmp_path, so_name=None):
    name = "fakepkg_" + tmp_path.name  # one package per test: nothing cached between them
    pkg = tmp_path / name
    pkg.mkdir()
    shutil.copy(os.path.join(ROOT, "python", "toonsynth", "_loader.py"), pkg / "_loader.py")
    (pkg / "__init__.py").write_text("from ._loader import load_native\n")
    if so_name:
        (pkg / so_name).write_bytes(b"not a shared object")
    spec = importlib.util.spec_from_file_location(name, pkg / "__init__.py", submodule_search_locations=[str(pkg)])
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod


def test_missing_module_says_how_to_build_it(tmp_path):
    mod = _load_package(tmp_path)
    with pytest.raises(ImportError, match="missing .*scripts/setup"):
        mod.load_native()


def test_module_for_another_python_names_both_versions(tmp_path):
    mod = _load_package(tmp_path, "_native.cpython-313-x86_64-linux-gnu.so")
    with pytest.raises(ImportError) as e:
        mod.load_native()
    msg = str(e.value)
    assert "built for another Python" in msg and "cpython-313" in msg and "Python 3.11" in msg and "Blender 5" in msg

"""The message a user sees when the compiled module is missing or was built for another Python."""
import importlib.util
import os
import shutil
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


@pytest.fixture(autouse=True)
def _no_build_dir(monkeypatch):
    """These tests load fake packages as an installed add-on does: no build folder named."""
    monkeypatch.delenv("TOONSYNTH_BUILD_DIR", raising=False)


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


def test_the_suite_runs_the_module_of_the_build_under_test():
    """The module imported here is the one TOONSYNTH_BUILD_DIR's build wrote, not a copy left in the checkout."""
    from conftest import BUILD
    import toonsynth
    assert os.path.dirname(toonsynth._native.__file__) == os.path.join(BUILD, "python", "toonsynth")


def test_a_named_build_folder_is_where_the_module_comes_from(tmp_path):
    """With TOONSYNTH_BUILD_DIR set, `import toonsynth` takes BUILD/python/toonsynth's module, not the
    checkout's copy (in a fresh interpreter: one process cannot load two copies of one pybind11 module)."""
    from conftest import BUILD
    import importlib.machinery
    import subprocess
    name = next(n for n in ("_native" + s for s in importlib.machinery.EXTENSION_SUFFIXES)
                if os.path.isfile(os.path.join(BUILD, "python", "toonsynth", n)))
    other = tmp_path / "other-build"
    (other / "python" / "toonsynth").mkdir(parents=True)
    shutil.copy(os.path.join(BUILD, "python", "toonsynth", name), other / "python" / "toonsynth" / name)
    env = dict(os.environ, TOONSYNTH_BUILD_DIR=str(other), PYTHONPATH=os.path.join(ROOT, "python"))
    r = subprocess.run([sys.executable, "-c", "import toonsynth; print(toonsynth._native.__file__)"],
                       env=env, capture_output=True, text=True, check=True)
    assert r.stdout.strip() == str(other / "python" / "toonsynth" / name)


def test_a_build_folder_without_the_module_is_an_error_naming_it(tmp_path, monkeypatch):
    mod = _load_package(tmp_path)
    monkeypatch.setenv("TOONSYNTH_BUILD_DIR", str(tmp_path / "nowhere"))
    with pytest.raises(ImportError, match=r"TOONSYNTH_BUILD_DIR=.*nowhere: no compiled module for Python 3\.11"):
        mod.load_native()

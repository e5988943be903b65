"""Loads the compiled core with a message a user can act on when it is missing or mismatched."""
import glob
import importlib.machinery
import importlib.util
import os
import sys

_HERE = os.path.dirname(os.path.abspath(__file__))
_BUILT_FOR = "3.11"  # Debian 12's python3, the interpreter Debian's Blender 3.4.1 embeds


class NativeModuleError(ImportError):
    pass


def _from_build(build):
    """The module a build folder made (it writes it to BUILD/python/toonsynth): the one to test."""
    folder = os.path.join(os.path.abspath(build), "python", "toonsynth")
    paths = [os.path.join(folder, "_native" + s) for s in importlib.machinery.EXTENSION_SUFFIXES]
    path = next((p for p in paths if os.path.isfile(p)), None)
    if path is None:
        raise NativeModuleError("TOONSYNTH_BUILD_DIR=%s: no compiled module for Python %d.%d in %s (build it: "
                                "cmake --build %s)" % (build, sys.version_info[0], sys.version_info[1], folder, build))
    name = __package__ + "._native"
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    sys.modules[name] = module  # `from . import _native` elsewhere in the package finds this one
    return module


def load_native():
    """The package's compiled module; with TOONSYNTH_BUILD_DIR set, the one that build folder made."""
    build = os.environ.get("TOONSYNTH_BUILD_DIR")
    if build:
        return _from_build(build)
    try:
        from . import _native  # noqa: F401  (relative: works as toonsynth or inside the add-on)
        return _native
    except ImportError as exc:
        running = "%d.%d" % sys.version_info[:2]
        found = sorted(os.path.basename(p) for p in glob.glob(os.path.join(_HERE, "_native*.so")))
        if not found:
            msg = ("ToonSynth's compiled module (_native) is missing from %s: run scripts/setup "
                   "(or scripts/package_addon for an installable zip)." % _HERE)
        elif not any(("cpython-%s" % running.replace(".", "")) in f for f in found):
            msg = ("ToonSynth's compiled module %s was built for another Python; this interpreter is "
                   "Python %s. Builds serve CPython %s (Debian's Blender 3.4.1 and Blender 4.x); "
                   "Blender 5 embeds Python 3.13 and needs a build for it (scripts/setup with that python)."
                   % (", ".join(found), running, _BUILT_FOR))
        else:
            msg = "ToonSynth's compiled module in %s failed to load: %s" % (_HERE, exc)
        raise NativeModuleError(msg) from exc

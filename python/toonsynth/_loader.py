"""Loads the compiled core with a message a user can act on when it is missing or mismatched."""
import glob
import os
import sys

_HERE = os.path.dirname(os.path.abspath(__file__))
_BUILT_FOR = "3.11"  # Debian 12's python3, the interpreter Debian's Blender 3.4.1 embeds


class NativeModuleError(ImportError):
    pass


def load_native():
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

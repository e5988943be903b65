"""BVH import through Blender's stock importer, made to work on Debian's Blender 3.4.1.

That build runs Python 3.11, where the stock importer's `open(path, 'rU')` raises
`ValueError: invalid mode: 'rU'` (fixed upstream in Blender 3.6). Only when the installed importer
still has that call, `open` is shadowed in its module for the duration of the call, mapping 'rU' to
'r'; elsewhere the stock importer runs untouched.

The file is read once with the bpy-free reader first: bad files get a one-line error naming them,
and the file's `Frame Time` is kept (as custom properties on the armature and its action) because
the importer keys one BVH frame per scene frame and leaves the scene at its own 24 fps.
Keys: action frame `frame_start + k` holds BVH frame k.
"""
import builtins
import contextlib
import os
import sys

import bpy
from bpy.props import EnumProperty, FloatProperty, StringProperty
from bpy_extras.io_utils import ImportHelper

from ..bvh_fk import BVHError, read_bvh

SOURCE_FPS = "toonsynth_source_fps"
SOURCE_FILE = "toonsynth_source_file"
FRAME_START = "toonsynth_frame_start"


class BVHImportError(ValueError):
    """A BVH file that could not be imported; the message is one line and names the file."""


def _stock_importer():
    import addon_utils
    if not hasattr(bpy.types, "IMPORT_ANIM_OT_bvh"):
        addon_utils.enable("io_anim_bvh", default_set=False)
    from io_anim_bvh import import_bvh
    return import_bvh


def needs_open_mode_fix(module):
    """True when the importer opens files with 'rU' and this Python (3.11+) rejects that mode."""
    return sys.version_info >= (3, 11) and "rU" in module.read_bvh.__code__.co_consts


@contextlib.contextmanager
def _open_mode_fix(module):
    if not needs_open_mode_fix(module):
        yield
        return

    def open_without_u(file, mode="r", *args, **kwargs):
        return builtins.open(file, mode.replace("U", "") or "r", *args, **kwargs)

    module.open = open_without_u  # a module global shadows the builtin for that module only
    try:
        yield
    finally:
        del module.open


def import_bvh(filepath, global_scale=1.0, frame_start=1, context=None):
    """Import a BVH as an armature with one action; returns the armature object.

    Raises BVHImportError (one line, naming the file) and leaves nothing behind on failure.
    """
    context = context or bpy.context
    path = os.path.abspath(bpy.path.abspath(filepath))
    if not os.path.isfile(path):
        raise BVHImportError("BVH '%s': no such file" % path)
    try:
        bvh = read_bvh(path)
    except BVHError as exc:
        raise BVHImportError(str(exc)) from None

    module = _stock_importer()
    before = {kind: set(getattr(bpy.data, kind)) for kind in ("objects", "armatures", "actions")}
    try:
        if context.mode != "OBJECT":
            bpy.ops.object.mode_set(mode="OBJECT")
        with _open_mode_fix(module):
            result = bpy.ops.import_anim.bvh(filepath=path, global_scale=global_scale, frame_start=frame_start,
                                            use_fps_scale=False, update_scene_fps=False,
                                            update_scene_duration=False)
        if "FINISHED" not in result:
            raise BVHImportError("BVH '%s': Blender's importer returned %s" % (path, sorted(result)))
        new = [o for o in bpy.data.objects if o not in before["objects"] and o.type == "ARMATURE"]
        if len(new) != 1:
            raise BVHImportError("BVH '%s': expected one new armature, got %d" % (path, len(new)))
        arm = new[0]
        action = arm.animation_data.action if arm.animation_data else None
        if action is None:
            raise BVHImportError("BVH '%s': the importer made no action" % path)
    except Exception as exc:
        _remove_new(before)
        if isinstance(exc, BVHImportError):
            raise
        raise BVHImportError("BVH '%s': import failed: %s" % (path, _last_line(exc))) from exc
    for idb in (arm, action):
        idb[SOURCE_FPS] = bvh.fps
        idb[SOURCE_FILE] = path
        idb[FRAME_START] = int(frame_start)
    return arm


def _last_line(exc):
    """The final 'Error: message' line of an exception that bpy.ops wrapped with a traceback."""
    lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip() and not ln.startswith("Location:")]
    return lines[-1] if lines else type(exc).__name__


def _remove_new(before):
    for kind in ("objects", "armatures", "actions"):
        coll = getattr(bpy.data, kind)
        for idb in [i for i in coll if i not in before[kind]]:
            coll.remove(idb)


class TOONSYNTH_OT_import_bvh(bpy.types.Operator, ImportHelper):
    """Import a BVH motion capture file (keeps the file's frame rate for sampling)"""
    bl_idname = "toonsynth.import_bvh"
    bl_label = "Import BVH (ToonSynth)"
    bl_options = {"REGISTER", "UNDO"}

    filename_ext = ".bvh"
    filter_glob: StringProperty(default="*.bvh", options={"HIDDEN"})
    global_scale: FloatProperty(name="Scale", default=1.0, min=1e-6)
    use_as: EnumProperty(name="Use As", default="NONE", options={"HIDDEN", "SKIP_SAVE"}, items=[
        ("NONE", "Nothing", "Only import the armature"),
        ("SOURCE", "Source", "Make it the ToonSynth source motion"),
        ("TARGET", "Target", "Add it as a ToonSynth target motion"),
    ])

    def execute(self, context):
        try:
            arm = import_bvh(self.filepath, self.global_scale, context=context)
        except BVHImportError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        s = context.scene.toonsynth
        action = arm.animation_data.action
        role = ""
        if self.use_as == "SOURCE":
            s.source_armature, s.source_action, role = arm, action, " as the source"
        elif self.use_as == "TARGET":
            t = s.targets.add()
            t.armature, t.action, role = arm, action, " as a target"
            s.active_target = len(s.targets) - 1
        self.report({"INFO"}, "Imported %s at %g fps%s" % (arm.name, arm[SOURCE_FPS], role))
        return {"FINISHED"}


def register():
    bpy.utils.register_class(TOONSYNTH_OT_import_bvh)


def unregister():
    bpy.utils.unregister_class(TOONSYNTH_OT_import_bvh)

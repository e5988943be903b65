"""Settings of the ToonSynth panel, stored in the .blend (scene.toonsynth), and the add-on preferences.

The run state (running, progress, status) is not stored here: it lives in background.STATE for the
session, so saving, undo and opening files cannot corrupt it. scene.toonsynth.running, .progress and
.status read it (read-only, never saved).
"""
import bpy
from bpy.props import (BoolProperty, CollectionProperty, EnumProperty, FloatProperty, FloatVectorProperty,
                       IntProperty,
                       PointerProperty, StringProperty)

from . import background
from ..job import field as job_field

DOCS_PAGE = "docs/user-guide.md"
# The add-on's name in Blender's preferences: the package above this one (toonsynth), as saved settings know it.
ADDON_NAME = __package__.rpartition(".")[0]


# The panel's settings that are job parameters, value for value: property -> (job key, label, tooltip).
# Each takes its type, default and range from that key's one definition in the job schema (job.py);
# panel_job.job_data writes them into the job by these keys.
JOB_SETTINGS = {
    "skip_tpose": ("source.skip_tpose", "Skip T-Pose",
                   "Leave out the T-pose reference frames motion-capture files often start with"),
    "in_place": ("in_place", "Walk in Place",
                 "Keep the character where it starts (it walks on the spot), so it can be drawn larger"),
    "window_n": ("N", "Motion Window",
                 "How many frames before and after each target frame are matched against the source motion: "
                 "more follows the painted timing more closely, fewer follows the target motion"),
    "weight_seg": ("guide_weights.seg", "Shape Guide",
                   "How strongly each body part keeps to its shape and place (more: cleaner parts, less "
                   "painterly texture)"),
    "weight_app": ("guide_weights.app", "Paint Guide",
                   "How strongly the painting follows the exemplar's colours at the same place of the body"),
    "boiling": ("smoothing.sigma_space", "Boiling",
                "Blur of the colour guide in pixels: more lets the paint change more from frame to frame, "
                "as in hand-painted animation"),
    "foot_contacts": ("foot_contacts", "Keep Feet Planted",
                      "Feet that touch the ground in the target motion stay still there (no sliding)"),
    "cyclic_source": ("cyclic_source", "Looping Source",
                      "The source motion is a loop: the motion search wraps around its ends"),
    "split_body": ("split_body", "Split Body",
                   "Match the upper and the lower body separately against the source (each body part "
                   "follows its own half)"),
    "seed": ("seed", "Seed",
             "Variation of the painting: the same settings and seed always give the same frames"),
}
JOB_KEYS = {prop: entry[0] for prop, entry in JOB_SETTINGS.items()}


def from_job(key, item=None, **narrower):
    """default (and min/max where the job has a range) of the property setting job `key`; `item`: one
    element of a list default (resolution); `narrower`: a tighter min/max of the panel's own."""
    f = job_field(key)
    default = f.default if item is None else f.default[item]
    if isinstance(f.types, tuple) and float in f.types:
        default = float(default)
    out = {"default": default}
    if f.lo is not None:
        out["min"] = f.lo
    if f.hi is not None:
        out["max"] = f.hi
    out.update(narrower)
    return out


def _job_setting_properties():
    """The properties of JOB_SETTINGS: a bool, int or float property as the job key's type is."""
    out = {}
    for prop, (key, label, tooltip) in JOB_SETTINGS.items():
        types = job_field(key).types
        kind = BoolProperty if types is bool else IntProperty if types is int else FloatProperty
        out[prop] = kind(name=label, description=tooltip, **from_job(key))
    return out


def _is_armature(self, obj):
    return obj.type == "ARMATURE"


class ToonSynthTarget(bpy.types.PropertyGroup):
    """One target motion: an armature and the action to synthesize for it."""
    armature: PointerProperty(name="Armature", type=bpy.types.Object, poll=_is_armature,
                              description="The armature whose motion is painted in the exemplar's style")
    action: PointerProperty(name="Action", type=bpy.types.Action,
                            description="Its motion to paint (empty: the armature's current action). The "
                                        "sequence goes to a folder named after the action")
    enabled: BoolProperty(name="Synthesize", default=True,
                          description="Paint this target when Synthesize runs (untick to skip it)")
    # How the motion was retargeted onto the source character (set when the motions are exported).
    retarget_scale: FloatProperty(name="Scale", default=0.0, options={"SKIP_SAVE"},
                                  description="Root travel scale onto the source: source leg length / this rig's")
    retarget_offset: FloatVectorProperty(name="Offset", size=3, default=(0.0, 0.0, 0.0), options={"SKIP_SAVE"},
                                         description="How far the first pelvis position moved onto the source's "
                                                     "start and ground line (source units)")


OUTPUT_FORMATS = [
    ("PNG8", "PNG 8-bit", "PNG with transparency, 8 bits per channel: small files, for most uses"),
    ("PNG16", "PNG 16-bit", "PNG with transparency, 16 bits per channel: for grading or compositing"),
    ("EXR16", "OpenEXR Half", "OpenEXR, 16-bit float: for compositing"),
    ("EXR32", "OpenEXR Float", "OpenEXR, 32-bit float: for compositing"),
    ("TIFF8", "TIFF 8-bit", "TIFF with transparency, 8 bits per channel"),
    ("TIFF16", "TIFF 16-bit", "TIFF with transparency, 16 bits per channel"),
]
FORMAT_EXT_BITS = {"PNG8": (".png", 8), "PNG16": (".png", 16), "EXR16": (".exr", 16), "EXR32": (".exr", 32),
                   "TIFF8": (".tif", 8), "TIFF16": (".tif", 16)}

EXISTING_FRAMES = [
    ("CHANGED", "Re-render Changed", "Frames already in the Output folder are kept when they were made with "
                                     "the current settings and painting, and made again otherwise"),
    ("OVERWRITE", "Overwrite", "Make every frame again, replacing the files in the Output folder"),
    ("KEEP", "Keep Existing", "Keep every frame already in the Output folder, whatever settings made it "
                              "(only missing frames are made)"),
]


def _own_format(self, context):
    # Width, Height or Frame Rate set on the panel itself (also from a script): they no longer follow
    # the scene's render settings.
    if self.use_scene_format:
        self.use_scene_format = False


def effective_resolution(s, scene=None):
    """(width, height) of the frames: the scene's render resolution (with its %) or the panel's own."""
    if s.use_scene_format:
        r = (scene or s.id_data).render
        pct = r.resolution_percentage / 100.0
        return max(16, int(r.resolution_x * pct)), max(16, int(r.resolution_y * pct))
    return s.resolution_x, s.resolution_y


def effective_fps(s, scene=None):
    if s.use_scene_format:
        r = (scene or s.id_data).render
        return r.fps / r.fps_base
    return s.fps


def _running(self):
    return background.running() is not None


def _progress(self):
    job = background.running()
    return job.snapshot()[0] if job is not None and job.started() else background.STATE.fraction


def _status(self):
    return background.STATE.status


class ToonSynthSettings(bpy.types.PropertyGroup):
    # Source: the motion the artist painted over.
    source_armature: PointerProperty(
        name="Source Armature", type=bpy.types.Object, poll=_is_armature,
        description="The armature whose motion the exemplar frames were painted over")
    source_action: PointerProperty(
        name="Source Action", type=bpy.types.Action,
        description="The motion the exemplar frames were painted over (empty: the armature's current action)")
    source_frame_start: IntProperty(name="Start", default=1,
                                    description="First frame of the source action to use")
    source_frame_end: IntProperty(name="End", default=0,
                                  description="Last frame of the source action to use (0: to its end)")
    exemplar_dir: StringProperty(name="Exemplar", subtype="DIR_PATH",
                                 description="Folder of the painted frames: one folder per painted frame "
                                             "(0000, 0003, ...), one image per body part in each")
    puppet_dir: StringProperty(name="Puppet", subtype="DIR_PATH",
                               description="Folder of the puppet cut from one painted frame (empty: Create "
                                           "Puppet makes it in the Output folder)")
    puppet_frame: IntProperty(name="Puppet Frame", default=0, min=0,
                              description="The painted frame the puppet is cut from (its folder number; 0 = "
                                          "the first source frame)")
    puppet_layers: StringProperty(name="Layer Order", default="",
                                  description="Body-part names from back to front, separated by commas (empty: "
                                              "the exemplar's layers.txt, else alphabetical)")

    # Targets.
    targets: CollectionProperty(type=ToonSynthTarget)
    active_target: IntProperty(default=0)

    # Camera and output.
    camera_mode: EnumProperty(name="Camera", items=[
        ("AUTO", "Side View", "Automatic: a side view framing the source and every target together"),
        ("SCENE", "Scene Camera", "Look through the scene's active camera"),
    ], default=job_field("camera").default.upper(),
        description="How the motions are seen: the drawing guides and the painted frames must use the same view")
    use_scene_format: BoolProperty(name="Scene Resolution and Frame Rate", default=True,
                                   description="Make the frames at the scene's render resolution and frame "
                                               "rate (Output Properties); untick to set them here")
    resolution_x: IntProperty(name="Width", **from_job("resolution", 0), subtype="PIXEL", update=_own_format,
                              description="Width of the drawing guides and of the painted frames, in pixels")
    resolution_y: IntProperty(name="Height", **from_job("resolution", 1), subtype="PIXEL", update=_own_format,
                              description="Height of the drawing guides and of the painted frames, in pixels")
    fps: FloatProperty(name="Frame Rate", **from_job("fps", min=1.0), update=_own_format,
                       description="Frames per second of the guides and the painted sequences (motions are "
                                   "resampled to it)")
    output_dir: StringProperty(name="Output", subtype="DIR_PATH", default="//toonsynth/",
                               description="Folder for the drawing guides, the puppet, the analysis and the "
                                           "painted sequences")
    output_format: EnumProperty(name="Format", items=OUTPUT_FORMATS, default="PNG8",
                                description="File format of the painted frames")
    existing_frames: EnumProperty(name="Existing Frames", items=EXISTING_FRAMES,
                                  default=job_field("output.existing").default.upper(),
                                  description="What to do with frames already in the Output folder")
    frame_range: StringProperty(name="Frames", default="",
                                description="Which target frames to make, e.g. 1-100,120 (empty: all)")

    # The job parameters (skip T-pose, walk in place, the style transfer settings): JOB_SETTINGS, added below.

    # The session's run state, read-only and never saved (background.STATE).
    running: BoolProperty(get=_running, description="A ToonSynth job runs in this session")
    progress: FloatProperty(name="Progress", get=_progress, min=0.0, max=1.0, subtype="FACTOR",
                            description="How far the running job is")
    progress_percent: FloatProperty(name="Progress", get=lambda self: 100.0 * _progress(self), min=0.0, max=100.0,
                                    subtype="PERCENTAGE", precision=0, description="How far the running job is")
    status: StringProperty(get=_status)


def docs_path():
    """The user guide: in the installed add-on, else in the checkout the add-on is linked from."""
    import os
    package = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))  # the add-on: toonsynth/
    checkout = os.path.dirname(os.path.dirname(os.path.dirname(os.path.realpath(__file__))))  # linked files
    for root in (package, checkout):
        p = os.path.join(root, DOCS_PAGE)
        if os.path.isfile(p):
            return p
    return None


class ToonSynthPreferences(bpy.types.AddonPreferences):
    bl_idname = ADDON_NAME

    workers: IntProperty(name="Frames at Once", **from_job("workers", max=256),
                         description="How many frames are analysed or painted at the same time (0: one per CPU "
                                     "core). The work always gives way to Blender's interface")

    def draw(self, context):
        layout = self.layout
        layout.prop(self, "workers")
        row = layout.row()
        path = docs_path()
        if path:
            row.operator("wm.path_open", text="User Guide", icon="HELP").filepath = path
        else:
            row.label(text="The user guide (docs/user-guide.md) is not installed with this copy", icon="HELP")


ToonSynthSettings.__annotations__.update(_job_setting_properties())
_classes = (ToonSynthTarget, ToonSynthSettings, ToonSynthPreferences)


def scene_settings_registration(classes, attribute, settings):
    """register() / unregister() of `classes` whose `settings` class lives on every scene as `attribute`."""
    register_classes, unregister_classes = bpy.utils.register_classes_factory(classes)

    def register():
        register_classes()
        setattr(bpy.types.Scene, attribute, PointerProperty(type=settings))

    def unregister():
        delattr(bpy.types.Scene, attribute)
        unregister_classes()
    return register, unregister


register, unregister = scene_settings_registration(_classes, "toonsynth", ToonSynthSettings)

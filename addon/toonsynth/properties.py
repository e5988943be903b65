"""Settings of the ToonSynth panel, stored in the .blend (scene.toonsynth)."""
import bpy
from bpy.props import (BoolProperty, CollectionProperty, EnumProperty, FloatProperty, FloatVectorProperty,
                       IntProperty,
                       PointerProperty, StringProperty)


def _is_armature(self, obj):
    return obj.type == "ARMATURE"


class ToonSynthTarget(bpy.types.PropertyGroup):
    """One target motion: an armature and the action to synthesize for it."""
    armature: PointerProperty(name="Armature", type=bpy.types.Object, poll=_is_armature)
    action: PointerProperty(name="Action", type=bpy.types.Action)
    enabled: BoolProperty(name="Synthesize", default=True)
    # How the motion was retargeted onto the source character (set when the motions are exported).
    retarget_scale: FloatProperty(name="Scale", default=0.0, options={"SKIP_SAVE"},
                                  description="Root travel scale onto the source: source leg length / this rig's")
    retarget_offset: FloatVectorProperty(name="Offset", size=3, default=(0.0, 0.0, 0.0), options={"SKIP_SAVE"},
                                         description="How far the first pelvis position moved onto the source's "
                                                     "start and ground line (source units)")


OUTPUT_FORMATS = [
    ("PNG8", "PNG 8-bit", "PNG with alpha, 8 bits per channel"),
    ("PNG16", "PNG 16-bit", "PNG with alpha, 16 bits per channel"),
    ("EXR16", "OpenEXR half", "OpenEXR, 16-bit float"),
    ("EXR32", "OpenEXR float", "OpenEXR, 32-bit float"),
    ("TIFF8", "TIFF 8-bit", "TIFF with alpha, 8 bits per channel"),
    ("TIFF16", "TIFF 16-bit", "TIFF with alpha, 16 bits per channel"),
]
FORMAT_EXT_BITS = {"PNG8": (".png", 8), "PNG16": (".png", 16), "EXR16": (".exr", 16), "EXR32": (".exr", 32),
                   "TIFF8": (".tif", 8), "TIFF16": (".tif", 16)}


class ToonSynthSettings(bpy.types.PropertyGroup):
    # Source: the motion the artist painted over.
    source_armature: PointerProperty(name="Source Armature", type=bpy.types.Object, poll=_is_armature,
                                     description="Armature of the source motion S_o (the one the exemplar frames were painted over)")
    source_action: PointerProperty(name="Source Action", type=bpy.types.Action)
    source_frame_start: IntProperty(name="Start", default=1, description="First frame of the source action to use")
    source_frame_end: IntProperty(name="End", default=0, description="Last frame of the source action (0 = to its end)")
    skip_tpose: BoolProperty(name="Skip T-Pose", default=True,
                             description="Drop leading T-pose reference frames (CMU files start with one)")
    exemplar_dir: StringProperty(name="Exemplar", subtype="DIR_PATH",
                                 description="Folder of painted, segmented source frames")
    puppet_dir: StringProperty(name="Puppet", subtype="DIR_PATH",
                               description="Template puppet folder (empty: Create Puppet writes <output>/puppet)")
    puppet_frame: IntProperty(name="Puppet Frame", default=0, min=0,
                              description="Exemplar frame (folder number, 0 = first source frame) the puppet is made from")
    puppet_layers: StringProperty(name="Layer Order", default="",
                                  description="Layer names back to front, comma-separated (empty: the exemplar's "
                                              "layers.txt, else alphabetical)")

    # Targets.
    targets: CollectionProperty(type=ToonSynthTarget)
    active_target: IntProperty(default=0)

    # Camera and output.
    camera_mode: EnumProperty(name="Camera", items=[
        ("AUTO", "Automatic Side View", "Orthographic side view framing source and targets"),
        ("SCENE", "Scene Camera", "Project through the scene's active camera"),
    ], default="AUTO")
    in_place: BoolProperty(name="Walk in Place", default=True,
                           description="Remove the pelvis' horizontal travel: the character stays where it starts")
    resolution_x: IntProperty(name="Width", default=1024, min=16, max=16384, subtype="PIXEL")
    resolution_y: IntProperty(name="Height", default=1024, min=16, max=16384, subtype="PIXEL")
    fps: FloatProperty(name="Frame Rate", default=24.0, min=1.0, max=240.0)
    output_dir: StringProperty(name="Output", subtype="DIR_PATH", default="//toonsynth/",
                               description="Folder the image sequences are written to")
    output_format: EnumProperty(name="Format", items=OUTPUT_FORMATS, default="PNG8")
    frame_range: StringProperty(name="Frames", default="",
                                description="Target frames to render, e.g. 1-100,120 (empty = all)")

    # Style transfer parameters.
    window_n: IntProperty(name="N", default=4, min=1, max=50,
                          description="Half window of the motion search: sub-sequences of 2N+1 poses")
    weight_seg: FloatProperty(name="Segmentation Weight", default=2.0, min=0.0, description="Weight of G_seg")
    weight_app: FloatProperty(name="Appearance Weight", default=1.0, min=0.0, description="Weight of G_app")
    boiling: FloatProperty(name="Boiling", default=5.0, min=0.0, max=100.0,
                           description="Blur of the appearance guide (σ_space, px): more = more frame-to-frame flicker")
    sigma_intensity: FloatProperty(name="Edge Sigma", default=1.0, min=0.01, max=255.0)
    foot_contacts: BoolProperty(name="Keep Feet Planted", default=True)
    cyclic_source: BoolProperty(name="Looping Source", default=False,
                                description="The source motion is a loop: the motion search wraps around its ends")
    split_body: BoolProperty(name="Split Body", default=False,
                             description="Match the upper and the lower body separately (each layer follows its half)")
    seed: IntProperty(name="Seed", default=0, min=0)

    # Progress of the running job (not meant to be edited).
    running: BoolProperty(default=False, options={"SKIP_SAVE"})
    progress: FloatProperty(default=0.0, min=0.0, max=1.0, subtype="FACTOR", options={"SKIP_SAVE"})
    status: StringProperty(default="", options={"SKIP_SAVE"})


_classes = (ToonSynthTarget, ToonSynthSettings)


def register():
    for c in _classes:
        bpy.utils.register_class(c)
    bpy.types.Scene.toonsynth = PointerProperty(type=ToonSynthSettings)


def unregister():
    del bpy.types.Scene.toonsynth
    for c in reversed(_classes):
        bpy.utils.unregister_class(c)

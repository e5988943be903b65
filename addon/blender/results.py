"""Show Results in Scene: each synthesized target where a Blender user composites.

Per enabled target with frames in <Output>/out/<target>/: an image-sequence plane ('ToonSynth Result
<target>') that exactly fills the ToonSynth camera's view (source and targets share that camera, so the
painted character stands where the target armature is seen), emission + transparency so it shows as
painted, and an image strip with Alpha Over blending in the Video Sequencer (channel 2, over whatever is
on channel 1). Both start at the target action's first frame and last as many frames as were synthesized.
"""
import os

import bpy
import numpy as np

from . import operators, painting, panel_job
from .review import world_at_pixel

RESULT_DISTANCE = 0.5 * painting.PAINT_DISTANCE  # in front of the drawing plane
STRIP_CHANNEL = 2


def target_sequences(context):
    """[(target motion, action, sorted frame paths)] of the enabled targets that have frames."""
    s = context.scene.toonsynth
    out = panel_job.settings_folder(s.output_dir, "Output", must_exist=False)
    ext = operators.FORMAT_EXT_BITS[s.output_format][0]
    found = []
    enabled = [t for t in s.targets if t.enabled]
    for motion, t in zip(panel_job.target_motions(s), enabled):
        folder = os.path.join(out, "out", motion["name"])
        names = sorted(f for f in os.listdir(folder) if f[:-len(ext)].isdigit() and f.endswith(ext)) \
            if os.path.isdir(folder) else []
        if names:
            action = t.action or t.armature.animation_data.action
            found.append((motion, action, [os.path.join(folder, f) for f in names]))
    if not found:
        raise panel_job.PanelError("Results: no synthesized frames of any enabled target in '%s': synthesize first"
                                   % os.path.join(out, "out"))
    return found


def _plane_mesh(name, corners):
    mesh = bpy.data.meshes.get(name) or bpy.data.meshes.new(name)
    mesh.clear_geometry()
    mesh.from_pydata([tuple(c) for c in corners], [], [(0, 1, 2, 3)])
    uv = mesh.uv_layers.new(name="UVMap") if not mesh.uv_layers else mesh.uv_layers[0]
    # corners: top-left, top-right, bottom-right, bottom-left of the image.
    for loop, coord in zip(mesh.loops, [(0, 1), (1, 1), (1, 0), (0, 0)]):
        uv.data[loop.index].uv = coord
    mesh.update()
    return mesh


def _material(name, img, start, n):
    mat = bpy.data.materials.get(name) or bpy.data.materials.new(name)
    mat.use_nodes = True
    mat.blend_method = "BLEND"
    mat.shadow_method = "NONE"
    nodes, links = mat.node_tree.nodes, mat.node_tree.links
    nodes.clear()
    tex = nodes.new("ShaderNodeTexImage")
    tex.image = img
    tex.interpolation = "Closest"
    tex.image_user.frame_start, tex.image_user.frame_duration, tex.image_user.frame_offset = start, n, 0
    tex.image_user.use_auto_refresh = True
    emit, clear, mix = nodes.new("ShaderNodeEmission"), nodes.new("ShaderNodeBsdfTransparent"), nodes.new("ShaderNodeMixShader")
    out = nodes.new("ShaderNodeOutputMaterial")
    links.new(tex.outputs["Color"], emit.inputs["Color"])
    links.new(tex.outputs["Alpha"], mix.inputs["Fac"])
    links.new(clear.outputs["BSDF"], mix.inputs[1])
    links.new(emit.outputs["Emission"], mix.inputs[2])
    links.new(mix.outputs["Shader"], out.inputs["Surface"])
    return mat


def show_results(context):
    """The planes and strips of every synthesized target; returns [(name, start, frame count)]."""
    from .operators import add_sequencer_strip, load_image_sequence
    s, scene = context.scene.toonsynth, context.scene
    out = panel_job.settings_folder(s.output_dir, "Output", must_exist=False)
    found = target_sequences(context)
    skel = panel_job.source_skeleton(context, out)  # the projection the targets share
    cam = painting.toonsynth_camera(context, skel)
    m = np.array(cam.matrix_world)
    fwd = -m[:3, 2] / np.linalg.norm(m[:3, 2])
    plane = (m[:3, 3] + fwd * RESULT_DISTANCE, m[:3, 0], m[:3, 1])
    w, h = skel.width, skel.height
    corners = [world_at_pixel(skel.projection, plane, np.array(p, np.float64)) for p in [(0, 0), (w, 0), (w, h), (0, h)]]
    shown = []
    for motion, action, paths in found:
        label = "ToonSynth Result %s" % motion["name"]
        start, n = int(round(action.frame_range[0])), len(paths)
        img = load_image_sequence(label, paths)
        obj = bpy.data.objects.get(label)
        mesh = _plane_mesh(label, corners)
        if obj is None:
            obj = bpy.data.objects.new(label, mesh)
            scene.collection.objects.link(obj)
        obj.data = mesh
        obj.matrix_world = np.eye(4).tolist()
        mat = _material(label, img, start, n)
        mesh.materials.clear()
        mesh.materials.append(mat)
        strip = add_sequencer_strip(scene, label, paths)
        strip.channel, strip.frame_start = STRIP_CHANNEL, start
        strip.blend_type = "ALPHA_OVER"
        shown.append((motion["name"], start, n))
    scene.frame_start = min(st for _, st, _ in shown)
    scene.frame_end = max(st + n - 1 for _, st, n in shown)
    return shown


class TOONSYNTH_OT_show_results(operators._Reporting, bpy.types.Operator):
    """Put every synthesized target into the scene: an image-sequence plane filling the ToonSynth camera's
    view and an Alpha Over strip in the Video Sequencer, at the target action's frames"""
    bl_idname = "toonsynth.show_results"
    bl_label = "Show Results in Scene"
    bl_options = {"REGISTER", "UNDO"}

    poll = classmethod(lambda cls, context: operators._settings_idle(context))

    def run(self, context):
        shown = show_results(context)
        text = ", ".join("%s at frames %d-%d" % (n, st, st + k - 1) for n, st, k in shown)
        operators.STATE.status = "In the scene: " + text
        self.report({"INFO"}, "Results in the scene (camera plane + Alpha Over strip): " + text)
        return {"FINISHED"}


_classes = (TOONSYNTH_OT_show_results,)


register, unregister = bpy.utils.register_classes_factory(_classes)

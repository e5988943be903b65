"""The ToonSynth panel in the 3D Viewport sidebar: a short main panel (what runs, warnings) and one
sub-panel per step, as Blender's own panels are laid out; plus the job's progress in the status bar."""
import bpy

from . import background, native_status
from .properties import effective_fps, effective_resolution

# Characters of a label line (with its icon, in a box) at Blender's default sidebar width.
WRAP = 25


class TOONSYNTH_UL_targets(bpy.types.UIList):
    """Target rows: tick box and names; the selected target's fields are below the list."""

    def draw_item(self, context, layout, data, item, icon, active_data, active_propname, index):
        arm = item.armature
        action = item.action or (arm.animation_data.action if arm and arm.animation_data else None)
        missing = arm is None or context.scene.objects.get(arm.name) != arm
        split = layout.split(factor=0.8)
        name = split.row()
        name.alert = missing
        if arm is None:
            name.label(text="(no armature)", icon="ERROR")
        elif missing:
            name.label(text="%s (deleted)" % arm.name, icon="ERROR")
        else:
            name.label(text=action.name if action else "%s: no action" % arm.name, icon="ARMATURE_DATA")
        split.prop(item, "enabled", text="")


class SidebarPanel:
    """A panel of the ToonSynth tab in the 3D Viewport sidebar, shown once the compiled module loads."""
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "ToonSynth"

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        cls.bl_idname = cls.__name__  # a panel's id is its class name, written once

    property_split = False  # labels left of the fields, as in Blender's own property panels

    @classmethod
    def poll(cls, context):
        return native_status.native_error() is None

    def draw(self, context):
        layout = self.layout
        layout.use_property_split = self.property_split
        layout.use_property_decorate = False
        layout.enabled = background.running() is None  # settings stay put while a job uses them
        self.draw_panel(layout, context.scene.toonsynth, context)


class _Sub(SidebarPanel):
    bl_parent_id = "TOONSYNTH_PT_main"
    property_split = True


class TOONSYNTH_PT_main(SidebarPanel, bpy.types.Panel):
    """What runs now and what the last run warned about; the steps are the sub-panels below."""
    bl_label = "ToonSynth"

    @classmethod
    def poll(cls, context):
        return True  # shown always: it says why the compiled module did not load

    def draw(self, context):
        layout = self.layout
        err = native_status.native_error()
        if err:
            _wrapped(layout.box(), err, "ERROR", alert=True)
            return
        job = background.running()
        state = background.STATE
        if job is not None:
            box = layout.box()
            _wrapped(box, state.status or "Working…", "SORTTIME")
            row = box.row(align=True)
            bar = row.row()
            bar.enabled = False  # shows the progress; cannot be dragged
            bar.prop(context.scene.toonsynth, "progress_percent", text="", slider=True)
            row.operator("toonsynth.cancel", text="", icon="CANCEL")
            box.label(text="Esc or ✕ cancels", icon="BLANK1")
        elif state.status:
            _wrapped(layout, state.status, "INFO")
        if state.warnings:
            box = layout.box()
            for w in state.warnings:
                _wrapped(box, w, "ERROR", alert=True)


class TOONSYNTH_PT_source(_Sub, bpy.types.Panel):
    bl_label = "Source"

    def draw_panel(self, layout, s, context):
        layout.operator("toonsynth.import_bvh", text="Import BVH…", icon="IMPORT").use_as = "SOURCE"
        _props(layout, s, source_armature="Armature", source_action="Action")
        col = layout.column(align=True)
        col.prop(s, "source_frame_start", text="Frame Start")
        col.prop(s, "source_frame_end", text="End")
        layout.prop(s, "skip_tpose")


class TOONSYNTH_PT_camera_output(_Sub, bpy.types.Panel):
    bl_label = "Camera & Output"

    def draw_panel(self, layout, s, context):
        _props(layout, s, "camera_mode", "in_place", use_scene_format="Scene Format")
        col = layout.column(align=True)
        if s.use_scene_format:
            r = context.scene.render
            col.prop(r, "resolution_x", text="Width")
            col.prop(r, "resolution_y", text="Height")
            col.prop(r, "resolution_percentage", text="%")
            (w, h), fps = effective_resolution(s), effective_fps(s)
            layout.label(text="%d × %d px, %g fps" % (w, h, fps), icon="BLANK1")
        else:
            col.prop(s, "resolution_x", text="Width")
            col.prop(s, "resolution_y", text="Height")
            layout.prop(s, "fps")
        _props(layout, s, "output_dir", "output_format")
        layout.operator("toonsynth.export_guides", icon="GREASEPENCIL")


class TOONSYNTH_PT_exemplar(_Sub, bpy.types.Panel):
    bl_label = "Exemplar & Puppet"

    def draw_panel(self, layout, s, context):
        _props(layout, s, "exemplar_dir", "puppet_dir", puppet_frame="Frame", puppet_layers="Layers")
        col = layout.column(align=True)
        col.operator("toonsynth.create_puppet", icon="OUTLINER_OB_ARMATURE")
        col.operator("toonsynth.analyze", icon="VIEWZOOM")


class TOONSYNTH_PT_targets(_Sub, bpy.types.Panel):
    bl_label = "Targets"

    def draw_panel(self, layout, s, context):
        row = layout.row()
        row.template_list("TOONSYNTH_UL_targets", "", s, "targets", s, "active_target", rows=3)
        col = row.column(align=True)
        col.operator("toonsynth.target_add", icon="ADD", text="")
        col.operator("toonsynth.target_remove", icon="REMOVE", text="")
        col.separator()
        col.operator("toonsynth.import_bvh", icon="IMPORT", text="").use_as = "TARGET"
        if 0 <= s.active_target < len(s.targets):
            t = s.targets[s.active_target]
            layout.prop(t, "armature")
            layout.prop(t, "action")
            if t.retarget_scale > 0:
                # How the target was fitted onto the source character (retargeting).
                layout.label(text="Scale %.3g, offset %.3g, %.3g, %.3g" % ((t.retarget_scale,) + tuple(t.retarget_offset)),
                             icon="CON_SIZELIKE")
        layout.prop(s, "frame_range")


class TOONSYNTH_PT_style(_Sub, bpy.types.Panel):
    bl_label = "Style"
    bl_options = {"DEFAULT_CLOSED"}

    def draw_panel(self, layout, s, context):
        layout.prop(s, "window_n", text="Window")
        col = layout.column(align=True)
        col.prop(s, "weight_seg", text="Shape")
        col.prop(s, "weight_app", text="Paint")
        _props(layout, s, "boiling", foot_contacts="Feet Planted")
        row = layout.row(align=True)
        row.prop(s, "cyclic_source", text="Loop", toggle=True)
        row.prop(s, "split_body", text="Split Body", toggle=True)
        layout.prop(s, "seed")


class TOONSYNTH_PT_render(_Sub, bpy.types.Panel):
    bl_label = "Render"

    def draw_panel(self, layout, s, context):
        layout.prop(s, "existing_frames", text="Existing")
        row = layout.row()
        row.scale_y = 1.4
        row.operator("toonsynth.synthesize", icon="RENDER_ANIMATION")
        row = layout.row(align=True)
        row.operator("toonsynth.preview", text="Preview", icon="IMAGE_DATA").show_in = "IMAGE_EDITOR"
        row.operator("toonsynth.preview", text="Sequencer", icon="SEQUENCE").show_in = "SEQUENCER"


def draw_status_bar(self, context):
    """Blender's own jobs show their progress in the status bar: so does ToonSynth's."""
    job = background.running()
    if job is None:
        return
    row = self.layout.row(align=True)
    row.label(text=job.verb, icon="SORTTIME")
    bar = row.row()
    bar.enabled = False
    bar.ui_units_x = 6
    bar.prop(context.scene.toonsynth, "progress_percent", text="", slider=True)
    row.operator("toonsynth.cancel", text="", icon="CANCEL", emboss=False)


def _props(layout, s, *names, **labelled):
    """layout.prop for each setting in turn: the names first, then name=label pairs."""
    for name in names:
        layout.prop(s, name)
    for name, label in labelled.items():
        layout.prop(s, name, text=label)


def _wrapped(layout, text, icon, alert=False):
    col = layout.column(align=True)
    col.alert = alert
    for i, line in enumerate(_wrap(text, WRAP)):
        col.label(text=line, icon=icon if i == 0 else "BLANK1")


def _wrap(text, width):
    words, lines, line = text.split(), [], ""
    for w in words:
        if len(line) + len(w) + 1 > width and line:
            lines.append(line)
            line = w
        else:
            line = (line + " " + w).strip()
    return lines + [line] if line else lines


_classes = (TOONSYNTH_UL_targets, TOONSYNTH_PT_main, TOONSYNTH_PT_source, TOONSYNTH_PT_camera_output,
            TOONSYNTH_PT_exemplar, TOONSYNTH_PT_targets, TOONSYNTH_PT_style, TOONSYNTH_PT_render)


_register_classes, _unregister_classes = bpy.utils.register_classes_factory(_classes)


def register():
    _register_classes()
    bpy.types.STATUSBAR_HT_header.append(draw_status_bar)


def unregister():
    bpy.types.STATUSBAR_HT_header.remove(draw_status_bar)
    _unregister_classes()

"""The ToonSynth panel in the 3D Viewport sidebar."""
import bpy

from . import native_status


class TOONSYNTH_UL_targets(bpy.types.UIList):
    def draw_item(self, context, layout, data, item, icon, active_data, active_propname, index):
        row = layout.row(align=True)
        row.prop(item, "enabled", text="")
        row.prop(item, "armature", text="", icon="ARMATURE_DATA")
        row.prop(item, "action", text="", icon="ACTION")


class TOONSYNTH_PT_main(bpy.types.Panel):
    bl_label = "ToonSynth"
    bl_idname = "TOONSYNTH_PT_main"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "ToonSynth"

    def draw(self, context):
        layout = self.layout
        s = context.scene.toonsynth
        err = native_status.native_error()
        if err:
            box = layout.box()
            box.alert = True
            for i, line in enumerate(_wrap(err, 48)):
                box.label(text=line, icon="ERROR" if i == 0 else "BLANK1")
            return

        col = layout.column()
        col.label(text="1. Source motion", icon="ARMATURE_DATA")
        col.operator("toonsynth.import_bvh", text="Import BVH…", icon="IMPORT")
        col.prop(s, "source_armature", text="Armature")
        col.prop(s, "source_action", text="Action")
        row = col.row(align=True)
        row.prop(s, "source_frame_start")
        row.prop(s, "source_frame_end")
        col.prop(s, "skip_tpose")

        col.separator()
        col.label(text="2. Camera and output", icon="CAMERA_DATA")
        col.prop(s, "camera_mode", text="")
        col.prop(s, "in_place")
        row = col.row(align=True)
        row.prop(s, "resolution_x")
        row.prop(s, "resolution_y")
        col.prop(s, "fps")
        col.prop(s, "output_dir")
        col.prop(s, "output_format")
        col.operator("toonsynth.export_guides", icon="GREASEPENCIL")

        col.separator()
        col.label(text="3. Painted exemplar and puppet", icon="BRUSH_DATA")
        col.prop(s, "exemplar_dir")
        col.prop(s, "puppet_dir")
        row = col.row(align=True)
        row.prop(s, "puppet_frame", text="Frame")
        row.prop(s, "puppet_layers", text="")
        col.operator("toonsynth.create_puppet", icon="OUTLINER_OB_ARMATURE")
        col.operator("toonsynth.analyze", icon="VIEWZOOM")

        col.separator()
        col.label(text="4. Targets", icon="ANIM")
        row = col.row()
        row.template_list("TOONSYNTH_UL_targets", "", s, "targets", s, "active_target", rows=2)
        sub = row.column(align=True)
        sub.operator("toonsynth.target_add", icon="ADD", text="")
        sub.operator("toonsynth.target_remove", icon="REMOVE", text="")
        if 0 <= s.active_target < len(s.targets) and s.targets[s.active_target].retarget_scale > 0:
            t = s.targets[s.active_target]
            col.label(text="Retargeted: scale %.3g, offset %.3g, %.3g, %.3g" % ((t.retarget_scale,) + tuple(t.retarget_offset)),
                      icon="CON_SIZELIKE")
        col.prop(s, "frame_range")

        col.separator()
        col.label(text="5. Style", icon="MOD_SMOOTH")
        col.prop(s, "window_n")
        col.prop(s, "weight_seg", text="Segmentation")
        col.prop(s, "weight_app", text="Appearance")
        col.prop(s, "boiling")
        col.prop(s, "foot_contacts")
        row = col.row(align=True)
        row.prop(s, "cyclic_source", toggle=True)
        row.prop(s, "split_body", toggle=True)
        col.prop(s, "seed")

        col.separator()
        if s.running:
            col.label(text=s.status or "Working…", icon="SORTTIME")
            col.prop(s, "progress", text="Progress", slider=True)
            col.label(text="Esc cancels", icon="CANCEL")
        else:
            row = col.row()
            row.scale_y = 1.4
            row.operator("toonsynth.synthesize", icon="RENDER_ANIMATION")
            row = col.row(align=True)
            row.operator("toonsynth.preview", icon="IMAGE_DATA").show_in = "IMAGE_EDITOR"
            row.operator("toonsynth.preview", text="Sequencer", icon="SEQUENCE").show_in = "SEQUENCER"
            if s.status:
                col.label(text=s.status, icon="INFO")


def _wrap(text, width):
    words, lines, line = text.split(), [], ""
    for w in words:
        if len(line) + len(w) + 1 > width and line:
            lines.append(line)
            line = w
        else:
            line = (line + " " + w).strip()
    return lines + [line] if line else lines


_classes = (TOONSYNTH_UL_targets, TOONSYNTH_PT_main)


def register():
    for c in _classes:
        bpy.utils.register_class(c)


def unregister():
    for c in reversed(_classes):
        bpy.utils.unregister_class(c)

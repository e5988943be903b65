"""Panels of the Grease Pencil path in the ToonSynth sidebar tab: paint, review and pin, results in the scene."""
import json

import bpy

from .panel import SidebarPanel


class TOONSYNTH_PT_paint(SidebarPanel, bpy.types.Panel):
    bl_label = "Paint in Grease Pencil"
    bl_order = 10

    def draw_panel(self, col, s, context):
        col.operator("toonsynth.setup_painting", icon="OUTLINER_OB_GREASEPENCIL")
        col.label(text="Draw each body part on its layer; key frame f = source frame f-1", icon="INFO")
        col.operator("toonsynth.export_gp_exemplar", icon="EXPORT")


class TOONSYNTH_PT_review(SidebarPanel, bpy.types.Panel):
    bl_label = "Review Registration"
    bl_order = 11

    def draw_panel(self, col, s, context):
        rs = context.scene.toonsynth_review
        row = col.row(align=True)
        row.operator("toonsynth.review_registration", text="", icon="TRIA_LEFT").step = -1
        row.operator("toonsynth.review_registration", icon="HIDE_OFF").step = 0
        row.operator("toonsynth.review_registration", text="", icon="TRIA_RIGHT").step = 1
        col.prop(rs, "iou_min")
        report = json.loads(rs.report) if rs.report else None
        if report:
            col.label(text="Frame %04d (%d of %d)" % (report["frame"], report["k"] + 1, report["count"]))
            for cells in [("layer", "overlap", "folds", "turn°")] + [
                    (name, "%.2f" % iou, str(flipped), "%.0f" % turn) for name, iou, flipped, turn in report["layers"]]:
                split = col.split(factor=0.4, align=True)
                split.label(text=cells[0])
                row = split.row(align=True)
                for c in cells[1:]:
                    row.label(text=c)
            for line in report["bad"] or ["every layer fits"]:
                # "frame NNNN layer: why" -> "layer: why" (the frame is in the header above)
                text = line.split(" ", 2)[2] if line.startswith("frame ") else line
                col.label(text=text, icon="ERROR" if report["bad"] else "CHECKMARK")
        col.separator()
        col.prop(rs, "pin_layer")
        row = col.row(align=True)
        row.operator("toonsynth.add_pin", icon="PINNED")
        row.operator("toonsynth.reanalyze_frame", icon="FILE_REFRESH")


class TOONSYNTH_PT_results(SidebarPanel, bpy.types.Panel):
    bl_label = "Results in Scene"
    bl_order = 12

    def draw_panel(self, col, s, context):
        col.operator("toonsynth.show_results", icon="IMAGE_DATA")


_classes = (TOONSYNTH_PT_paint, TOONSYNTH_PT_review, TOONSYNTH_PT_results)


register, unregister = bpy.utils.register_classes_factory(_classes)

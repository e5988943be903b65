"""Run by scripts/bench_gp_export inside Blender: ADDON_DIR WORK SIZE FRAMES LAYERS."""
import os
import sys
import time

import bpy
import numpy as np
from mathutils import Vector

addon_dir, work, size, frames, layers = sys.argv[sys.argv.index("--") + 1:]
size, frames, layers = int(size), int(frames), int(layers)
sys.path.insert(0, addon_dir)
import addon_utils  # noqa: E402

addon_utils.enable("toonsynth", default_set=True, handle_error=None)
from toonsynth.blender import painting, review  # noqa: E402

scene = bpy.context.scene
s = scene.toonsynth
# No source motion: the bench feeds the export a camera's projection directly (what Set Up Painting would
# have made from the source skeleton) and times its two halves.
cam = bpy.data.objects.new("BenchCam", bpy.data.cameras.new("BenchCam"))
cam.data.type, cam.data.ortho_scale = "ORTHO", 2.0
cam.location = (0, -10, 1)
cam.rotation_euler = (np.pi / 2, 0, 0)
scene.collection.objects.link(cam)
scene.camera = cam
scene.render.resolution_x = scene.render.resolution_y = size
bpy.context.view_layer.update()
from toonsynth.blender.projection import camera_projection  # noqa: E402
P = camera_projection(cam, size, size, scene).matrix
obj = painting.gp_painting_object(bpy.context)
obj.matrix_world = cam.matrix_world @ __import__("mathutils").Matrix.Translation((0, 0, -5))
names = ["layer_%02d" % l for l in range(layers)]
mats = [painting.gp_material("Bench %d" % l, painting.layer_swatch(l, layers)) for l in range(layers)]
for m in mats:
    obj.data.materials.append(m)
for n in names:
    obj.data.layers.new(n)
m = np.array(obj.matrix_world)
plane = (m[:3, 3], m[:3, 0], m[:3, 1])
inv = obj.matrix_world.inverted()
rng = np.random.default_rng(0)
for l, n in enumerate(names):
    for f in range(frames):
        fr = obj.data.layers[n].frames.new(f + 1)
        c = rng.uniform(0.2, 0.8, 2) * size
        ang = np.linspace(0, 2 * np.pi, 160, endpoint=False)
        blob = c + np.stack([np.cos(ang), np.sin(ang)], 1) * (0.08 * size * (1 + 0.2 * np.sin(3 * ang)))[:, None]
        line = c + np.stack([np.linspace(-0.15, 0.15, 48), 0.05 * np.sin(np.linspace(0, 6, 48))], 1) * size
        for pts, width, cyclic in ((blob, 20, True), (line, 60, False)):
            st = fr.strokes.new()
            st.material_index, st.line_width, st.use_cyclic = l, width, cyclic
            st.points.add(len(pts))
            co = np.array([list(inv @ Vector(review.world_at_pixel(P, plane, p))) for p in pts])
            st.points.foreach_set("co", co.ravel())
            st.points.foreach_set("pressure", rng.uniform(0.5, 1.0, len(pts)))
def cpu():  # this process and its finished children (the rasterizing processes)
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


workers = int(os.environ.get("BENCH_GP_WORKERS", "0"))  # rasterizing processes (0 = one per core)
changes = []  # scene frame changes while the strokes are read (each one redraws the viewport in the UI)
bpy.app.handlers.frame_change_pre.append(lambda scene, *_: changes.append(scene.frame_current))
t0, c0 = time.monotonic(), cpu()
data, warnings = painting.collect_painting(bpy.context, obj, names, P, frames)
t1 = time.monotonic()
bpy.app.handlers.frame_change_pre.clear()
written = painting.write_exemplar(data, names, os.path.join(work, "exemplar"), size, size, workers=workers)
t2, c2 = time.monotonic(), cpu()
n_png = sum(1 for d in os.listdir(os.path.join(work, "exemplar")) if d.isdigit()
            for _ in os.listdir(os.path.join(work, "exemplar", d)))
print("bench gp export: %d frames x %d layers at %d²: %d PNGs, read strokes %.2f s (%d frame changes), "
      "rasterize + write %.2f s, total %.2f s wall, %.2f s CPU (%d CPUs, %s rasterizing processes, load average %.1f)"
      % (frames, layers, size, n_png, t1 - t0, len(changes), t2 - t1, t2 - t0, c2 - c0, os.cpu_count(),
         workers or "one per core", os.getloadavg()[0]),
      flush=True)

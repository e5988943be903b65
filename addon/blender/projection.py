"""World points -> output pixels (x right, y down, origin at the top-left corner of the image).

Either through a scene camera (perspective or orthographic, from the camera's own projection
matrix so sensor fit, shift and lens are Blender's), or through an automatic orthographic side view
that frames every given motion at once, so a source and its targets share one camera.
A projection is a 3x4 homogeneous matrix: [x w, y w, w] = P [p, 1].
"""
import numpy as np

from ..projection import (Projection, ProjectionError, check_resolution,  # noqa: F401 (re-exported)
                              auto_side_projection, remove_travel, side_view_axis)


def camera_projection(camera, width, height, scene=None):
    """Projection through a Blender camera object for a width x height output."""
    import bpy
    check_resolution(width, height)
    if camera is None or camera.type != "CAMERA":
        raise ProjectionError("camera: %r is not a camera object" % getattr(camera, "name", camera))
    scene = scene or bpy.context.scene
    depsgraph = bpy.context.evaluated_depsgraph_get()
    proj = np.array(camera.calc_matrix_camera(depsgraph, x=int(width), y=int(height),
                                              scale_x=scene.render.pixel_aspect_x,
                                              scale_y=scene.render.pixel_aspect_y), dtype=np.float64)
    view = np.array(camera.matrix_world.inverted(), dtype=np.float64)
    # clip space -> pixels: x = (ndc_x + 1) W / 2, y = (1 - ndc_y) H / 2, kept homogeneous in w.
    to_pixels = np.array([[width / 2.0, 0.0, 0.0, width / 2.0],
                          [0.0, -height / 2.0, 0.0, height / 2.0],
                          [0.0, 0.0, 0.0, 1.0]])
    kind = "orthographic" if camera.data.type == "ORTHO" else "perspective"
    return Projection(to_pixels @ proj @ view, width, height, kind)

"""Bindings of the blend and render stages: shapes, dtypes, numbers and clear errors."""
import numpy as np
import pytest

from toonsynth import _native


def lattice(nx, ny, h, x0=10.0, y0=10.0):
    xs, ys = np.meshgrid(x0 + h * np.arange(nx + 1), y0 + h * np.arange(ny + 1))
    v = np.stack([xs.ravel(), ys.ravel()], axis=1).astype(np.float64)
    tris = []
    for j in range(ny):
        for i in range(nx):
            a = j * (nx + 1) + i
            tris += [(a, a + 1, a + nx + 2), (a, a + nx + 2, a + nx + 1)]
    return v, np.array(tris, np.int32)


def rotate(v, angle):
    c = v.mean(axis=0)
    r = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    return (v - c) @ r.T + c


def test_arap_blend_of_rotations_keeps_the_shape():
    v, t = lattice(8, 12, 6)
    solver = _native.BlendSolver(v, t)
    out = solver.blend([rotate(v, -np.pi / 3), rotate(v, np.pi / 3)], [0.5, 0.5])
    assert out.shape == v.shape and out.dtype == np.float64
    assert np.abs(out - v).max() < 1e-4
    angles, stretch = solver.rotation_stretch(rotate(v, 0.4))
    assert angles.shape == (len(t),) and stretch.shape == (len(t), 2, 2)
    assert np.allclose(angles, 0.4) and np.allclose(stretch, np.eye(2))


def test_blend_errors_name_the_argument():
    v, t = lattice(3, 3, 10)
    solver = _native.BlendSolver(v, t)
    with pytest.raises(ValueError, match="sum to 1"):
        solver.blend([v, v], [0.5, 0.6])
    with pytest.raises(ValueError, match="empty vote"):
        solver.blend([], [])
    with pytest.raises(ValueError, match="different topology"):
        solver.blend([v, v[:-1]], [0.5, 0.5])
    with pytest.raises(ValueError, match="rest"):
        _native.BlendSolver(np.zeros((4, 3)), t)
    with pytest.raises(ValueError, match="triangles"):
        _native.BlendSolver(v, t.astype(np.float32))


def test_texture_and_field_blends():
    a = np.zeros((2, 2, 4), np.float32)
    a[..., 0] = 1
    a[..., 3] = 1
    b = np.zeros((2, 2, 4), np.float32)  # fully transparent: adds no colour
    out = _native.blend_textures([a, b], [0.5, 0.5])
    assert out.dtype == np.float32 and out.shape == (2, 2, 4)
    assert np.allclose(out[..., 0], 1) and np.allclose(out[..., 3], 0.5)
    f = _native.blend_fields([np.ones((3, 4, 2), np.float32), np.full((3, 4, 2), 3, np.float32)], [0.5, 0.5])
    assert np.allclose(f, 2)
    with pytest.raises(ValueError, match="fields"):
        _native.blend_fields([np.ones((3, 4, 3), np.float32)], [1.0])


def arm_layers():
    """An arm: shoulder -> elbow -> wrist along y = 50, upper arm and forearm layers joined at the elbow."""
    canvas = (100, 160)
    tex0 = np.zeros(canvas + (4,), np.uint8)
    tex0[42:58, 12:88] = (255, 0, 0, 255)
    tex1 = np.zeros(canvas + (4,), np.uint8)
    tex1[42:58, 72:148] = (0, 0, 255, 255)
    return [dict(name="upper", rgba=tex0, attachments=[(0, 20.0, 50.0), (1, 80.0, 50.0)]),
            dict(name="fore", rgba=tex1, attachments=[(1, 80.0, 50.0), (2, 140.0, 50.0)])]


ARM_JUNCTIONS = [(0, 1, (80.0, 50.0), (80.0, 50.0))]


def arm_puppet():
    """The poser of the arm, built from its prepared puppet; its layers as the tests read them (the
    lattice meshes and textures the poser holds)."""
    prepared = _native.PreparedPuppet(100, 160, arm_layers(), ARM_JUNCTIONS, joint_count=3)
    poser = _native.PuppetPoser(prepared, [-1, 0, 1])
    layers = [dict(rest=m.rest, triangles=m.triangles, texture=l["rgba"]) for m, l in zip(prepared.meshes, arm_layers())]
    joints = np.array([[20, 50], [80, 50], [140, 50]], np.float64)
    return poser, layers, joints


def test_target_guides_end_to_end():
    poser, layers, joints = arm_puppet()
    target = joints + np.array([30.0, 20.0])
    meshes = [[l["rest"], l["rest"]] for l in layers]
    g = _native.target_guides(poser, [0.5, 0.5], [joints, joints], meshes, target_joints=target,
                              size=(220, 140), mode=_native.BlendMode.ARAP_BLEND)
    assert g["labels"].shape == (140, 220) and g["labels"].dtype == np.int32
    assert g["seg"].shape == (140, 220, 3) and g["seg"].dtype == np.uint8
    assert g["app"].shape == (140, 220, 4) and g["app"].dtype == np.float32
    assert np.abs(g["posed"][0] - (layers[0]["rest"] + [30, 20])).max() < 1e-4
    upper = g["labels"] == _native.label_id(0)
    fore = g["labels"] == _native.label_id(1)
    assert upper.sum() > 500 and fore.sum() > 500
    assert g["app"][upper][:, 0].min() > 0.99 and g["app"][fore][:, 2].min() > 0.99
    # G_app of the upper arm depends on upper-arm pixels only: repainting the forearm changes nothing there.
    repainted = g["rgba"].copy()
    repainted[fore] = (0.0, 1.0, 0.0, 1.0)
    app2 = _native.appearance_guide(repainted, g["labels"], 5.0)
    assert np.array_equal(app2[upper], g["app"][upper])
    assert np.abs(app2[fore][:, 1] - 1).max() < 1e-6
    seen = []
    _native.target_guides(poser, [1.0], [joints], [[l["rest"]] for l in layers], target_joints=target,
                          size=(220, 140), mode=_native.BlendMode.ARAP_BLEND, progress=seen.append)
    assert seen and seen[-1] == 1.0
    with pytest.raises(ValueError, match="empty vote"):
        _native.target_guides(poser, [], [], [[], []], target_joints=target, size=(220, 140))
    with pytest.raises(ValueError, match="residuals"):
        _native.target_guides(poser, [1.0], [joints], [[l["rest"]] for l in layers], target_joints=target,
                              size=(220, 140), mode=_native.BlendMode.FULL)


def test_poser_is_built_from_the_prepared_puppet():
    """The template skeleton is each joint at the mean of its attachment points (by hand here), and the
    poser holds the prepared lattice meshes: the template skeleton gives back the rest meshes."""
    layers = arm_layers()
    layers[1]["attachments"] = [(1, 84.0, 52.0), (2, 140.0, 50.0)]
    prepared = _native.PreparedPuppet(100, 160, layers, ARM_JUNCTIONS, joint_count=4)
    want = np.array([[20, 50], [82, 51], [140, 50], [np.nan, np.nan]])
    assert np.array_equal(prepared.template_joints, want, equal_nan=True)
    prepared = _native.PreparedPuppet(100, 160, arm_layers(), ARM_JUNCTIONS, joint_count=3)
    poser = _native.PuppetPoser(prepared, [-1, 0, 1])
    assert poser.num_layers == 2
    rest = [m.rest for m in prepared.meshes]
    joints = np.array([[20, 50], [80, 50], [140, 50]], np.float64)
    posed = poser.pose(rest, joints)
    assert max(np.abs(p - r).max() for p, r in zip(posed, rest)) < 1e-6
    # Moving the template skeleton by (30, 20) moves every layer by it.
    moved = poser.pose(rest, joints + [30.0, 20.0])
    assert max(np.abs(p - r - [30.0, 20.0]).max() for p, r in zip(moved, rest)) < 1e-6


def test_poser_rejects_bad_puppets():
    layers = arm_layers()
    prepared = _native.PreparedPuppet(100, 160, [layers[0], dict(layers[1], attachments=[])], [], joint_count=3)
    with pytest.raises(ValueError, match=r"layers\[1\]: has no attachments"):
        _native.PuppetPoser(prepared, [-1, 0, 1])
    prepared = _native.PreparedPuppet(100, 160, layers, ARM_JUNCTIONS, joint_count=3)
    with pytest.raises(ValueError, match="parents: has 2 entries for 3 template joints"):
        _native.PuppetPoser(prepared, [-1, 0])
    with pytest.raises(ValueError, match="iterations"):
        options = _native.PoseOptions()
        options.iterations = -1
        _native.PuppetPoser(prepared, [-1, 0, 1], options)
    with pytest.raises(TypeError):
        _native.PuppetPoser(layers, [-1, 0, 1])
    labels = np.zeros((100, 160), np.int32)
    labels[45, 20] = 15
    prepared = _native.PreparedPuppet(100, 160, [dict(layers[0], labels=labels), layers[1]], [], joint_count=3)
    with pytest.raises(ValueError, match="layer 'upper': at most 14 sub-labels are supported, got 15"):
        _native.PuppetPoser(prepared, [-1, 0, 1])
    labels[45, 20] = -1
    prepared = _native.PreparedPuppet(100, 160, [dict(layers[0], labels=labels), layers[1]], [], joint_count=3)
    with pytest.raises(ValueError, match="layer 'upper': sub-label -1 is negative"):
        _native.PuppetPoser(prepared, [-1, 0, 1])


def test_pose_options_reach_the_poser():
    """A forearm 20 px longer: its rigid bone frame moves it 10 px off the elbow. Without ARAP iterations
    (PoseOptions.iterations = 0) the elbow junction stays 10 px open; the default iterations close most of it."""
    prepared = _native.PreparedPuppet(100, 160, arm_layers(), ARM_JUNCTIONS, joint_count=3)
    rest = [m.rest for m in prepared.meshes]
    target = np.array([[20, 50], [80, 50], [160, 50]], np.float64)

    def elbow(layer, posed):  # where the layer puts the template point (80, 50): mean of the 4 pixel centres
        m = _native.composed_map(rest[layer], prepared.meshes[layer].triangles, posed[layer], (79, 49, 2, 2))
        return m.reshape(-1, 2).mean(axis=0)

    default = _native.PoseOptions().iterations
    gap = {}
    for iterations in (0, default):
        options = _native.PoseOptions()
        options.iterations = iterations
        posed = _native.PuppetPoser(prepared, [-1, 0, 1], options).pose(rest, target)
        gap[iterations] = np.linalg.norm(elbow(1, posed) - elbow(0, posed))
    assert abs(gap[0] - 10.0) < 1e-3
    assert default > 0 and gap[default] < 0.2 * gap[0]


def test_guides_on_an_exemplar_frame():
    back = np.zeros((20, 30, 4), np.uint8)
    back[:, :15] = (200, 10, 10, 255)
    front = np.zeros((20, 30, 4), np.uint8)
    front[:, 15:] = (10, 10, 200, 255)
    comp = _native.composite_layers([back, front])
    seg = _native.segmentation_guide(comp["labels"])
    assert len({tuple(c) for c in seg.reshape(-1, 3)}) == 2
    app = _native.appearance_guide(comp["rgba"], comp["labels"], 5.0)
    assert np.allclose(app[:, :15, :3], np.array([200, 10, 10]) / 255, atol=1e-6)
    assert np.allclose(app[:, 15:, :3], np.array([10, 10, 200]) / 255, atol=1e-6)
    with pytest.raises(ValueError, match="labels"):
        _native.appearance_guide(comp["rgba"], comp["labels"][:5], 5.0)


def test_target_guides_can_be_cancelled():
    poser, layers, joints = arm_puppet()
    flag = _native.CancelFlag()
    flag.set()
    with pytest.raises(_native.Cancelled):
        _native.target_guides(poser, [1.0], [joints], [[l["rest"]] for l in layers], target_joints=joints,
                              size=(160, 100), mode=_native.BlendMode.ARAP_BLEND, cancel=flag)


def test_cropped_textures_and_fields_render_like_full_canvas_ones():
    """The analysis keeps each layer's P_t / P_r only over its crop: same guides as full-canvas images."""
    poser, layers, joints = arm_puppet()
    h, w = layers[0]["texture"].shape[:2]
    rng = np.random.default_rng(4)
    crops, full_tex, full_res, crop_tex, crop_res = [], [], [], [], []
    for l in layers:
        ys, xs = np.nonzero(l["texture"][..., 3])
        x0, y0 = max(0, xs.min() - 3), max(0, ys.min() - 3)
        x1, y1 = min(w, xs.max() + 4), min(h, ys.max() + 4)
        crops.append((int(x0), int(y0), int(x1 - x0), int(y1 - y0)))
        tex = [l["texture"].copy() for _ in range(2)]
        res = [np.zeros((h, w, 2), np.float32) for _ in range(2)]
        for t, r in zip(tex, res):
            t[y0:y1, x0:x1, :3] = rng.integers(0, 256, (y1 - y0, x1 - x0, 3))
            r[y0:y1, x0:x1] = rng.uniform(-1.5, 1.5, (y1 - y0, x1 - x0, 2))
        full_tex.append(tex)
        full_res.append(res)
        crop_tex.append([t[y0:y1, x0:x1].copy() for t in tex])
        crop_res.append([r[y0:y1, x0:x1].copy() for r in res])
    meshes = [[l["rest"], l["rest"]] for l in layers]
    common = dict(target_joints=joints + np.array([5.0, 3.0]), size=(220, 140), mode=_native.BlendMode.FULL)
    a = _native.target_guides(poser, [0.3, 0.7], [joints, joints], meshes, residuals=full_res, textures=full_tex,
                              **common)
    b = _native.target_guides(poser, [0.3, 0.7], [joints, joints], meshes, residuals=crop_res, textures=crop_tex,
                              crops=crops, **common)
    assert (a["labels"] > 0).sum() > 1000
    assert np.array_equal(a["labels"], b["labels"])
    assert np.abs(a["rgba"] - b["rgba"]).max() < 1e-5
    with pytest.raises(ValueError, match="crop"):
        _native.target_guides(poser, [0.3, 0.7], [joints, joints], meshes, residuals=crop_res, textures=full_tex,
                              crops=crops, **common)


def test_painted_frames_sampled_at_their_own_pose_give_back_their_pixels():
    """PaintedFrame: a painted frame voted alone and posed on its own skeleton shows exactly its painted
    layers (P_t read from them through the same composed map); a misfit is a clear error."""
    poser, layers, joints = arm_puppet()
    rng = np.random.default_rng(7)
    painted = []
    for l in layers:
        p = l["texture"].copy()
        inside = p[..., 3] > 0
        p[inside, :3] = rng.integers(0, 256, (inside.sum(), 3))  # grain that any resampling would blur
        painted.append(p)
    crops = [(8, 38, 84, 24), (68, 38, 84, 24)]
    zero = [np.zeros((c[3], c[2], 2), np.float32) for c in crops]
    frame = _native.PaintedFrame(poser, painted, [l["rest"] for l in layers], zero, crops)
    assert frame.num_layers == 2 and frame.map(0).shape == (24, 84, 2)
    g = _native.target_guides(poser, [1.0], [joints], [[l["rest"]] for l in layers], residuals=[[z] for z in zero],
                              crops=crops, painted=[frame], target_joints=joints, size=(160, 100),
                              draw_order=[1, 0])
    truth = _native.composite_layers([painted[1], painted[0]])
    assert np.array_equal(g["labels"] > 0, truth["labels"] > 0)
    assert np.abs(g["rgba"] - truth["rgba"]).max() < 1e-5
    with pytest.raises(ValueError, match="frame_layers"):
        _native.PaintedFrame(poser, painted[:1], [l["rest"] for l in layers], zero, crops)
    with pytest.raises(ValueError, match="frame_labels"):
        _native.PaintedFrame(poser, painted, [l["rest"] for l in layers], zero, crops,
                             frame_labels=[np.zeros((5, 5), np.uint8), None])
    with pytest.raises(ValueError, match="painted"):
        _native.target_guides(poser, [0.5, 0.5], [joints, joints], [[l["rest"]] * 2 for l in layers],
                              residuals=[[z, z] for z in zero], crops=crops, painted=[frame], target_joints=joints,
                              size=(160, 100))

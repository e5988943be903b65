"""Registration on small canvases (the 64² and 128² demo jobs the farm and bad-input tests run): every
layer of every painted frame registers. Oracles the code does not compute: the template layer's own
alpha (the frame layer pulled back through P_d + P_r must cover it) and the demo's stylized skeleton
(the S_p the exemplar frames were posed on)."""
import json
import os

import numpy as np
import pytest

from toonsynth import analysis
from toonsynth.demo import write_demo
from toonsynth.demo.job import make_puppet
from toonsynth.skeleton_file import load_skeleton

# Measured on seed 3, 8 frames (docs/puppet.md, "Small canvases"): worst layer IoU 0.74 at 64², 0.86 at
# 128²; worst joint 1.2 and 1.85 px (2.5 at 128² and a foot off its paint at 64² when layers painted whole
# were taken for cut ones). A forearm is 30 px at 64²: one pixel off its outline costs ~0.1 IoU.
BARS = {64: (0.65, 2.0), 128: (0.75, 2.25)}


@pytest.fixture(scope="module", params=sorted(BARS))
def small_demo(request, tmp_path_factory):
    size = request.param
    out = str(tmp_path_factory.mktemp("small%d" % size))
    data = os.path.join(out, "data")
    write_demo(data, size=size, seed=3, frames=8, workers=1)
    make_puppet(data, os.path.join(out, "puppet"))
    with open(os.path.join(data, "manifest.json")) as f:
        manifest = json.load(f)
    return size, out, manifest


def test_every_layer_of_every_frame_registers_on_a_small_canvas(small_demo):
    size, out, manifest = small_demo
    data = os.path.join(out, "data")
    source = load_skeleton(os.path.join(data, manifest["source"]["path"])).joints
    truth = load_skeleton(os.path.join(data, manifest["source"]["stylized_path"]))
    an = analysis.Analyzer(os.path.join(out, "puppet"), registration={"max_iterations": 20})
    frames = analysis.exemplar_frames(os.path.join(data, "exemplar", "layers"), an.layer_names, len(source))
    assert len(frames) == 8
    ious, joint_err = {}, []
    for i, paths in frames:
        layers, labels = an.load_frame(paths)
        r = an.analyze_frame(layers, labels, source[i])  # raises AnalysisError when a layer lands off its paint
        for l, name in enumerate(an.layer_names):
            x, y, w, h = r["crops"][l]
            tmpl = an.template_alpha[l][y:y + h, x:x + w] >= 128
            pulled_back = r["textures"][l][..., 3] >= 128
            ious[(i, name)] = (tmpl & pulled_back).sum() / max(1, (tmpl | pulled_back).sum())
        for j, name in enumerate(an.puppet["joint_names"]):
            if name in truth.names:
                joint_err.append(np.linalg.norm(r["stylized_joints"][j] - truth.joints[i][list(truth.names).index(name)]))
    worst = min(ious, key=ious.get)
    min_iou, max_joint = BARS[size]
    print("%d²: worst layer IoU %.3f (frame %d %s), mean %.3f; S_p mean %.2f, max %.2f px"
          % (size, ious[worst], worst[0], worst[1], np.mean(list(ious.values())), np.mean(joint_err), max(joint_err)))
    assert ious[worst] >= min_iou
    assert max(joint_err) <= max_joint

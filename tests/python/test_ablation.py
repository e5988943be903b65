"""scripts/ablation draws each blend mode as a job renders it: its frames are the job's own frame files."""
import os
import subprocess
import sys

import numpy as np

from conftest import ROOT
from toonsynth import _native, pipeline
from toonsynth.demo.job import make_puppet, write_job
from toonsynth.job import load_job

SIZE, FRAME = 128, 4


def test_the_ablation_renders_each_blend_mode_as_the_job_does(tmp_path):
    # The figure's frames against the oracle of the product's own path: the same demo job rendering the
    # frame with that blend (for full, the job's default synthesis.frame) in pipeline.synthesize.
    env = dict(os.environ, TMPDIR=str(tmp_path), PYTHONPATH=os.path.join(ROOT, "python"))
    subprocess.run([os.path.join(ROOT, "scripts", "ablation"), str(tmp_path / "ablation.png"), str(SIZE), str(FRAME),
                    str(tmp_path / "frames")], check=True, env=env, cwd=tmp_path, stdout=subprocess.DEVNULL)
    figure = _native.read_image(str(tmp_path / "ablation.png"))
    assert figure.shape[1] > 4 * SIZE // 4 and figure.shape[0] > 2 * SIZE // 4  # four columns of guide + frame

    subprocess.run([sys.executable, "-m", "toonsynth.demo", str(tmp_path / "job" / "data"), "--size", str(SIZE),
                    "--frames", "12"], check=True, env=env, cwd=tmp_path, stdout=subprocess.DEVNULL)
    job = load_job(write_job(str(tmp_path / "job"), make_puppet(str(tmp_path / "job" / "data"),
                                                                str(tmp_path / "job" / "puppet")), SIZE))
    assert job["synthesis"]["frame"] == "rectified"
    target = job["targets"][0]["name"]
    for mode in ("skeleton", "full"):
        pattern = str(tmp_path / "job" / mode / "{target}" / "####.png")
        run = dict(job, blend=mode, output=dict(job["output"], pattern=pattern, contact_sheet=False, preview=False))
        written = pipeline.synthesize(run, frames=str(FRAME), targets=[target])[target]
        ours, theirs = _native.read_image(str(tmp_path / "frames" / (mode + ".png"))), _native.read_image(written[0])
        assert ours.shape == theirs.shape == (SIZE, SIZE, 4) and (ours[..., 3] > 0).mean() > 0.02
        assert np.array_equal(ours, theirs), mode

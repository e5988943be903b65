import json
import os

import numpy as np
import pytest

from toonsynth import frame_files, job, outputs, _native


def write_job(tmp_path, **over):
    (tmp_path / "in").mkdir(exist_ok=True)
    data = {"source": {"skeleton": "in/src.npz"}, "targets": [{"skeleton": "in/run.npz"}],
            "exemplar": "in/exemplar", "puppet": "in/puppet", "output": {"pattern": "out/{target}/####.png"}}
    data.update(over)
    p = tmp_path / "job.json"
    p.write_text(json.dumps(data))
    return str(p)


def test_defaults_filled_and_paths_resolved(tmp_path):
    j = job.load_job(write_job(tmp_path))
    assert j["N"] == 4 and j["guide_weights"] == {"seg": 2.0, "app": 1.0}
    assert j["smoothing"] == {"sigma_space": 5.0}
    assert j["source"]["skeleton"] == str(tmp_path / "in" / "src.npz")
    assert j["targets"][0]["name"] == "run"
    assert j["output"]["pattern"] == str(tmp_path / "out" / "{target}" / "####.png")


@pytest.mark.parametrize("over,needle", [
    ({"colour": 1}, "unknown key 'colour'"),
    ({"N": "4"}, "'N' must be an integer"),
    ({"N": True}, "'N' must be an integer"),
    ({"resolution": [1024]}, "'resolution'"),
    ({"smoothing": {"sigma_space": -1}}, "'smoothing.sigma_space'"),
    ({"smoothing": {"sigma": 1}}, "unknown key 'smoothing.sigma'"),
    ({"targets": [{"skeleton": "a.npz", "bvh": "b.bvh"}]}, "'targets[0]' needs exactly one"),
    ({"targets": []}, "'targets' is empty"),
    ({"output": {"pattern": "out/frame.png"}}, "'output.pattern' needs a ####"),
    ({"output": {"pattern": "out/####.jpg"}}, "must end in .png"),
    ({"output": {"pattern": "out/####.exr", "bits": 8}}, "'output.bits' 8 does not fit .exr"),
    ({"output": {"pattern": "in/exemplar/####.png"}}, "overlaps the input 'exemplar'"),
    ({"cache": "in/puppet/cache"}, "'cache'"),
    ({"blend": "fancy"}, "'blend' must be 'skeleton', 'arap', 'residual' or 'full'"),
    ({"N": 0}, "'N' must be 1..50, got 0"),
    ({"fps": 0}, "'fps' must be in (0, 240], got 0"),
    ({"workers": -1}, "'workers' must be >= 0 (0 = all cores), got -1"),
    ({"version": 2}, "'version' must be 1, got 2"),
    ({"camera": "top"}, "'camera' must be 'auto' or 'scene', got \"top\""),
    ({"output": {"pattern": "out/####.png", "bits": 12}}, "'output.bits' must be 8, 16 or 32, got 12"),
    ({"smoothing": {"sigma_intensity": "x", "sigma": 1}}, "unknown key 'smoothing.sigma'"),
])
def test_bad_jobs_name_the_field(tmp_path, over, needle):
    path = write_job(tmp_path, **over)
    with pytest.raises(job.JobError) as e:
        job.load_job(path)
    msg = str(e.value)
    assert needle in msg and path in msg and "\n" not in msg


def test_retired_sigma_intensity_loads_with_one_warning(tmp_path, capsys):
    # A job written before smoothing.sigma_intensity was retired: it loads, says once that the key is
    # ignored (naming the file and the key), and its other settings stand.
    path = write_job(tmp_path, smoothing={"sigma_space": 3.0, "sigma_intensity": 1.0})
    j = job.load_job(path)
    assert j["smoothing"] == {"sigma_space": 3.0}
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and path in err[0] and "'smoothing.sigma_intensity'" in err[0] and "no longer used" in err[0]


def test_unreadable_and_malformed_job_files(tmp_path):
    with pytest.raises(job.JobError, match="cannot read job file"):
        job.load_job(str(tmp_path / "missing.json"))
    p = tmp_path / "bad.json"
    p.write_text('{"N": 4,')
    with pytest.raises(job.JobError, match="not valid JSON"):
        job.load_job(str(p))


def test_frame_ranges():
    assert frame_files.parse_frame_range("1-3,7, 5") == [1, 2, 3, 5, 7]
    assert frame_files.parse_frame_range("", range(1, 4)) == [1, 2, 3]
    with pytest.raises(frame_files.FrameRangeError, match="outside"):
        frame_files.parse_frame_range("1-10", range(1, 6))
    with pytest.raises(frame_files.FrameRangeError, match="backwards"):
        frame_files.parse_frame_range("5-2")
    with pytest.raises(frame_files.FrameRangeError, match="bad frame range item"):
        frame_files.parse_frame_range("1-2-3")
    assert frame_files.frame_path("/o/{target}/f_####.png", 7, target="run") == "/o/run/f_0007.png"


def test_resume_skips_written_frames_and_atomic_write(tmp_path, capsys):
    pattern = str(tmp_path / "####.png")
    img = np.full((8, 8, 4), 0.5, np.float32)
    outputs.write_frame(frame_files.frame_path(pattern, 2), img)
    assert "Saved: '%s'" % frame_files.frame_path(pattern, 2) in capsys.readouterr().out
    assert frame_files.frames_to_do(pattern, [1, 2, 3]) == [1, 3]
    assert sorted(os.listdir(tmp_path)) == ["0002.png"]  # no temporary file left behind
    back = _native.read_image(frame_files.frame_path(pattern, 2))
    assert back.dtype == np.uint8 and back.shape == (8, 8, 4) and np.all(back == 128)


@pytest.mark.parametrize("ext,bits,dtype", [(".png", 16, np.uint16), (".tif", 8, np.uint8), (".exr", 32, np.float32)])
def test_output_formats(tmp_path, ext, bits, dtype):
    img = np.random.default_rng(0).random((5, 6, 4)).astype(np.float32)
    p = str(tmp_path / ("a" + ext))
    outputs.write_frame(p, img, bits, announce=False)
    back = _native.read_image(p)
    assert back.dtype == dtype and back.shape == img.shape
    assert np.abs(outputs.to_float(back) - img).max() <= (1 / 255 if bits == 8 else 1e-4)


def test_contact_sheet(tmp_path):
    a = np.zeros((40, 20, 4), np.uint8)
    a[..., 0] = 255
    a[..., 3] = 255
    p = outputs.contact_sheet([("red", [a, a]), ("empty", [np.zeros((10, 10, 4), np.uint8)])], str(tmp_path / "s.png"), cell=64)
    s = _native.read_image(p)
    assert s.shape == (128, 128, 3)
    assert tuple(s[32, 96]) == (255, 0, 0)          # centre of the second red cell
    assert tuple(s[96, 96]) == (250, 248, 242)      # transparent image shows the paper colour

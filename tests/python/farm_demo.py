"""The tiny demo job the farm tests share: 64², an 8-frame source walk (N = 3), two targets of different
lengths (sneak 48 frames, run 32) rendered over frames 1-8, and helpers to copy it and run its CLI."""
import hashlib
import json
import os
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
SIZE = 64
FRAMES = 8


def make_demo(folder):
    """Writes the demo data, puppet and job.json (one worker: the reference is a single process)."""
    from toonsynth.demo import write_demo
    from toonsynth.demo.job import make_puppet, write_job
    data = os.path.join(folder, "data")
    write_demo(data, size=SIZE, seed=3, frames=8, workers=1)
    manifest = make_puppet(data, os.path.join(folder, "puppet"))
    path = write_job(folder, manifest, SIZE)
    with open(path) as f:
        job = json.load(f)
    job.update({"N": 3, "frame_range": "1-%d" % FRAMES, "workers": 1})
    with open(path, "w") as f:
        json.dump(job, f, indent=1)
    return path


def variant(job_path, name, **changes):
    """A copy of the job beside it writing to <name>/{target}/####.png (same cache: analysed once)."""
    with open(job_path) as f:
        data = json.load(f)
    data["output"]["pattern"] = "%s/{target}/####.png" % name
    for k, v in changes.items():
        if v is None:
            data.pop(k, None)
        elif isinstance(v, dict) and isinstance(data.get(k), dict):
            data[k].update(v)
        else:
            data[k] = v
    p = os.path.join(os.path.dirname(job_path), name + ".json")
    with open(p, "w") as f:
        json.dump(data, f)
    return p


def out_dir(job_path, name, target):
    return os.path.join(os.path.dirname(job_path), name, target)


def digests(folder, only_frames=True):
    """{file name: sha256} of a target's output folder (the numbered frames, or every file)."""
    out = {}
    for n in sorted(os.listdir(folder)):
        p = os.path.join(folder, n)
        if os.path.isfile(p) and (not only_frames or (n[:4].isdigit() and n.endswith(".png"))):
            with open(p, "rb") as f:
                out[n] = hashlib.sha256(f.read()).hexdigest()
    return out


def cli_cmd(*args):
    return [sys.executable, "-m", "toonsynth", *args]


def cli_env(**extra):
    return dict(os.environ, PYTHONPATH=os.path.join(ROOT, "python"), **extra)


def cli(*args, **kw):
    return subprocess.run(cli_cmd(*args), capture_output=True, text=True, env=cli_env(), **kw)


def movie_frames(path):
    """Frames in a movie, counted by decoding it (ffprobe)."""
    r = subprocess.run(["ffprobe", "-v", "error", "-count_frames", "-select_streams", "v:0",
                        "-show_entries", "stream=nb_read_frames", "-of", "csv=p=0", path],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    return int(r.stdout.strip())

"""The demo jobs the tests share, made through the demo's own job writer at tiny sizes, variants of them,
and helpers to run the CLI. The farm tests' job: 64², an 8-frame source walk (N = 3), two targets of
different lengths (sneak 48 frames, run 32) rendered over frames 1-8."""
import hashlib
import json
import os
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
SIZE = 64
FRAMES = 8


def merge_into(data, changes):
    """The job dict with `changes` applied: a dict merges into the job's dict of that key (the caller's
    keys win, the job's others stay), None removes the key, anything else replaces it."""
    for k, v in changes.items():
        if v is None:
            data.pop(k, None)
        elif isinstance(v, dict) and isinstance(data.get(k), dict):
            data[k].update(v)
        else:
            data[k] = v
    return data


def make_demo_job(folder, size, seed, frames, **changes):
    """Writes the demo data (a `frames`-frame source walk at size²), its puppet and job.json with
    `changes` merged in (one worker making the data); returns the job path."""
    from toonsynth.demo import write_demo
    from toonsynth.demo.job import make_puppet, write_job
    data = os.path.join(folder, "data")
    write_demo(data, size=size, seed=seed, frames=frames, workers=1)
    path = write_job(folder, make_puppet(data, os.path.join(folder, "puppet")), size)
    if changes:
        with open(path) as f:
            job = merge_into(json.load(f), changes)
        with open(path, "w") as f:
            json.dump(job, f, indent=1)
    return path


def reference_demo(folder):
    """The farm tests' job (one worker) with its frames 1-8 rendered by one process into ref/: the
    reference."""
    job = make_demo_job(folder, SIZE, 3, FRAMES, N=3, frame_range="1-%d" % FRAMES, workers=1)
    r = cli("run", variant(job, "ref"), "--quiet")
    assert r.returncode == 0, r.stderr
    return job


def variant(job_path, name, **changes):
    """A copy of the job beside it writing to <name>/{target}/####.png (same cache: analysed once), with
    `changes` merged in as merge_into does (output={...} changes only the keys it names)."""
    with open(job_path) as f:
        data = json.load(f)
    data["output"]["pattern"] = "%s/{target}/####.png" % name
    merge_into(data, changes)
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

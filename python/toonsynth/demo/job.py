"""The built-in demo as a real job: generated data -> template puppet -> job file -> analyze + synthesize.

    python3 -m toonsynth.demo.job OUT_DIR [--size 512] [--seed 0] [--frames 1-8]

Writes OUT_DIR/data (the generated character, walk, exemplar frames, targets; docs/demo.md),
OUT_DIR/puppet (the template puppet, made from the template layers and skeleton exactly as a user
makes one with "Create Puppet"), OUT_DIR/job.json, and the synthesized sequences under OUT_DIR/out.
"""
import argparse
import json
import os
import sys

import numpy as np


def make_puppet(data_dir, puppet_dir):
    """Template puppet from the demo's neutral-pose layers and skeleton (the user's Create Puppet)."""
    from ..puppet_create import create_puppet
    from ..puppet_file import read_labels, read_rgba, save_puppet
    with open(os.path.join(data_dir, "manifest.json")) as f:
        m = json.load(f)
    t = m["template"]
    layers = [(l["name"], read_rgba(os.path.join(data_dir, l["image"]))) for l in t["layers"]]
    follows = {l["name"]: l["follows"] for l in t["layers"]}
    labels = {l["name"]: read_labels(os.path.join(data_dir, l["sublabels"]["map"]))
              for l in t["layers"] if l.get("sublabels")}
    puppet = create_puppet(layers, np.asarray(t["pose"], np.float64), follows=follows, labels=labels or None)
    save_puppet(puppet_dir, puppet)
    return m


def write_job(out_dir, manifest, size):
    data = os.path.join(out_dir, "data")
    job = {
        "version": 1,
        "source": {"skeleton": os.path.relpath(os.path.join(data, manifest["source"]["path"]), out_dir)},
        "targets": [{"skeleton": os.path.relpath(os.path.join(data, t["path"]), out_dir), "name": t["name"]}
                    for t in manifest["targets"]],
        "exemplar": os.path.relpath(os.path.join(data, "exemplar", "layers"), out_dir),
        "puppet": "puppet",
        "resolution": [size, size],
        "fps": manifest["fps"],
        "seed": manifest["seed"],
        "cache": "cache",
        "output": {"pattern": "out/{target}/####.png", "contact_sheet": True, "preview": True},
    }
    path = os.path.join(out_dir, "job.json")
    with open(path + ".tmp", "w") as f:
        json.dump(job, f, indent=2)
    os.replace(path + ".tmp", path)
    return path


def main(argv=None):
    ap = argparse.ArgumentParser(prog="python3 -m toonsynth.demo.job", description=__doc__.splitlines()[0])
    ap.add_argument("out_dir")
    ap.add_argument("--size", type=int, default=512)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--frames", help="target frames to render (default all)")
    ap.add_argument("--workers", type=int, default=0)
    a = ap.parse_args(argv)
    from . import write_demo
    from .. import cli
    out = os.path.abspath(a.out_dir)
    data = os.path.join(out, "data")
    if not os.path.isfile(os.path.join(data, "manifest.json")):
        print("demo: generating the character, walk, exemplar frames and targets in %s" % data, flush=True)
        write_demo(data, size=a.size, seed=a.seed)
    manifest = make_puppet(data, os.path.join(out, "puppet"))
    job = write_job(out, manifest, a.size)
    print("demo: job %s" % job, flush=True)
    args = ["run", job] + (["--frames", a.frames] if a.frames else []) + (["--workers", str(a.workers)] if a.workers else [])
    return cli.main(args)


if __name__ == "__main__":
    sys.exit(main())

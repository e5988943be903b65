"""Frames already on disk are re-rendered when they were made with other settings (a key per frame
beside them), all re-rendered (overwrite) or all kept (keep); the command line honours it."""
import os

import pytest

import numpy as np

from toonsynth import _native, frame_files
from toonsynth.job import load_job

from test_pipeline import cli, demo_job, tree_digest, variant  # noqa: F401 (fixture)


def _touch(path, keys_dir, key=None):
    # A real (tiny) frame: the resume rule also re-renders files that do not decode.
    _native.write_image(path, np.zeros((2, 2, 4), np.uint8))
    if key is not None:
        frame_files.write_frame_key(path, key, keys_dir)


def test_frames_to_do_by_key_and_policy(tmp_path):
    (tmp_path / "out").mkdir()
    pattern = str(tmp_path / "out" / "####.png")
    keys = str(tmp_path / "keys")
    key_of = lambda f: "k%d" % f
    _touch(frame_files.frame_path(pattern, 1), keys, "k1")      # made with these settings
    _touch(frame_files.frame_path(pattern, 2), keys, "other")   # made with other settings
    _touch(frame_files.frame_path(pattern, 3), keys)            # no key (an older run, or killed before its key)
    wanted = [1, 2, 3, 4]
    todo = lambda **kw: frame_files.frames_to_do(pattern, wanted, key_of=key_of, keys_dir=keys, **kw)
    assert todo() == [2, 3, 4]
    assert todo(existing="keep") == [4]
    assert todo(existing="overwrite") == wanted
    assert frame_files.frames_to_do(pattern, wanted) == [4]  # no key given: only what is missing
    assert sorted(os.listdir(tmp_path / "out")) == ["0001.png", "0002.png", "0003.png"]  # images only
    # The same file names in another folder have keys of their own.
    other = str(tmp_path / "other" / "####.png")
    os.makedirs(os.path.dirname(other))
    _touch(frame_files.frame_path(other, 1), keys)
    assert frame_files.frames_to_do(other, [1], key_of=key_of, keys_dir=keys) == [1]
    with pytest.raises(ValueError, match="existing: must be one of changed, overwrite, keep"):
        frame_files.frames_to_do(pattern, wanted, existing="sometimes")


def _saved(result):
    return sorted(os.path.basename(ln[len("Saved: '"):-1]) for ln in result.stdout.splitlines()
                  if ln.startswith("Saved: "))


def test_cli_re_renders_frames_made_with_other_settings(demo_job):
    job = variant(demo_job, "keyed", frame_range="1-2", workers=1)
    folder = os.path.join(os.path.dirname(job), "keyed", "sneak")
    assert _saved(cli("synthesize", job, "--target", "sneak")) == ["0001.png", "0002.png"]
    assert _saved(cli("synthesize", job, "--target", "sneak")) == []          # same settings: kept
    reseeded = variant(demo_job, "keyed", frame_range="1-2", workers=1, seed=7)  # same output, new seed
    assert _saved(cli("synthesize", reseeded, "--target", "sneak")) == ["0001.png", "0002.png"]
    fresh = variant(demo_job, "fresh7", frame_range="1-2", workers=1, seed=7)
    assert cli("synthesize", fresh, "--target", "sneak").returncode == 0
    pngs = lambda d: {k: v for k, v in tree_digest(d).items() if k[0].isdigit() and k.endswith(".png")}
    assert pngs(folder) == pngs(os.path.join(os.path.dirname(job), "fresh7", "sneak"))
    kept = variant(demo_job, "keyed", frame_range="1-2", workers=1, seed=9,
                   output={"existing": "keep", "pattern": "keyed/{target}/####.png", "preview": False})
    assert load_job(kept)["output"]["existing"] == "keep"
    assert _saved(cli("synthesize", kept, "--target", "sneak")) == []
    assert _saved(cli("synthesize", kept, "--target", "sneak", "--existing", "overwrite")) == ["0001.png", "0002.png"]

"""Inside Blender: every panel setting that is a job parameter has the job schema's default and stays within
its range, and where a native stage reads it, the native struct's default too (three definitions that
must agree; the job's is the one the others are made from or checked against)."""
import os

import bpy


def _rna(cls, name):
    return cls.bl_rna.properties[name]


def test_panel_job_and_native_defaults_agree(addon):
    from toonsynth.blender import properties
    from toonsynth import _native, job
    cls = properties.ToonSynthSettings
    checked = []
    for prop, key in properties.JOB_KEYS.items():
        p, f = _rna(cls, prop), job.field(key)
        assert p.default == f.default, "%s (job %s): panel %r, job %r" % (prop, key, p.default, f.default)
        assert (p.type == "BOOLEAN") == (f.types is bool), (prop, p.type, f.types)
        if f.lo is not None:
            assert p.hard_min > f.lo if f.lo_open else p.hard_min >= f.lo, (prop, p.hard_min, f.lo)
        if f.hi is not None:
            assert p.hard_max <= f.hi, (prop, p.hard_max, f.hi)
        if f.native is not None and not f.native_differs:
            native = getattr(getattr(_native, f.native[0])(), f.native[1])
            assert p.default == native, "%s: panel %r, native %s.%s %r" % (prop, p.default, *f.native, native)
        checked.append(key)
    # The style settings the native stages read are all on the panel.
    assert {"N", "smoothing.sigma_space", "foot_contacts", "cyclic_source", "split_body",
            "guide_weights.seg", "guide_weights.app", "seed"} <= set(checked)
    assert "sigma_intensity" not in cls.bl_rna.properties  # retired: it changed no frame


def test_panel_settings_that_are_not_one_to_one_agree_too(addon):
    from toonsynth.blender import properties
    from toonsynth import job
    cls = properties.ToonSynthSettings
    res = job.field("resolution")
    for i, prop in enumerate(("resolution_x", "resolution_y")):
        p = _rna(cls, prop)
        assert (p.default, p.hard_min, p.hard_max) == (res.default[i], res.lo, res.hi), prop
    fps = _rna(cls, "fps")
    assert fps.default == job.field("fps").default and job.field("fps").lo < fps.hard_min <= fps.hard_max <= 240
    for prop, key in (("camera_mode", "camera"), ("existing_frames", "output.existing")):
        p, f = _rna(cls, prop), job.field(key)
        assert p.default == f.default.upper(), prop
        assert {e.identifier for e in p.enum_items} == {c.upper() for c in f.choices}, prop
    fmt = _rna(cls, "output_format").default
    assert properties.FORMAT_EXT_BITS[fmt] == (os.path.splitext(job.field("output.pattern").default)[1],
                                               job.field("output.bits").default)
    workers = properties.ToonSynthPreferences.bl_rna.properties["workers"]
    assert (workers.default, workers.hard_min) == (job.field("workers").default, job.field("workers").lo)

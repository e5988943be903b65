"""Every user parameter is defined once, in the job schema: its native struct's default agrees with it
(or the schema says why it differs on purpose), the Python wrappers take the native defaults, and the
job reference documents the schema's defaults. The panel's side is tests/blender/test_parameters_agree.py."""
import os
import re

import numpy as np
import pytest

from toonsynth import _native, job, motion_style as motion

DOC = os.path.join(os.path.dirname(__file__), "..", "..", "docs", "job-format.md")
LINKED = [(key, f) for key, f in job.fields() if f.native is not None]


def native_default(f):
    cls, attr = f.native
    return getattr(getattr(_native, cls)(), attr)


def test_the_native_links_cover_the_style_parameters():
    # The parameters the native stages read, each linked to its struct field (a link dropped from the
    # schema would silently stop being checked).
    assert {k for k, _ in LINKED} == {
        "N", "cyclic_source", "split_body", "smoothing.sigma_space", "foot_contacts",
        "registration.max_iterations", "registration.affine_start", "registration.stop_push", "synthesis.patch_size",
        "synthesis.uniformity", "synthesis.search_vote_iters", "synthesis.patchmatch_iters"}


@pytest.mark.parametrize("key,f", LINKED, ids=[k for k, _ in LINKED])
def test_job_default_agrees_with_the_native_struct(key, f):
    native = native_default(f)
    if f.native_differs:
        # A deliberate difference (the job's default is measured to be the better one for its use):
        # it must still be a difference, else the note is stale.
        assert native != f.default, "%s: the native default is now the job's; drop native_differs" % key
    else:
        assert type(native) is type(f.default) or isinstance(f.default, float), key
        assert native == f.default, "%s: job %r, native %s.%s %r" % (key, f.default, *f.native, native)


def test_python_wrappers_take_the_native_defaults():
    # The wrappers' own keyword defaults are the structs' (read once from the compiled module).
    assert motion.WINDOW_RADIUS == _native.SearchOptions().window_radius == job.field("N").default
    feet = _native.FootContactOptions()
    for fn in (motion.detect_foot_contacts, motion.plant_feet):
        kw = fn.__kwdefaults__
        assert (kw["max_speed"], kw["max_height"], kw["min_frames"]) == (feet.max_speed, feet.max_height,
                                                                         feet.min_frames)
    kw = motion.transfer_style.__kwdefaults__
    assert kw["window_radius"] == job.field("N").default
    assert kw["foot_contacts"] == job.field("foot_contacts").default
    assert kw["split_body"] == job.field("split_body").default
    assert kw["cyclic_source"] == job.field("cyclic_source").default


def _doc_defaults():
    """{key: default text} from the reference table of docs/job-format.md."""
    rows = {}
    with open(DOC, encoding="utf-8") as f:
        for line in f:
            m = re.match(r"\| `([^`]+)`(?: / `\.(\w+)`)? \| [^|]+ \| ([^|]+) \|", line)
            if m:
                rows[m.group(1)] = m.group(3).strip()
                if m.group(2):  # guide_weights.seg / .app: "2 / 1"
                    first, second = rows[m.group(1)].split(" / ")
                    rows[m.group(1)] = first
                    rows[m.group(1).rsplit(".", 1)[0] + "." + m.group(2)] = second
    return rows


def _as_doc(value):
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float) and value.is_integer():
        return str(int(value))
    if isinstance(value, list):
        return "[%s]" % ", ".join(str(v) for v in value)
    return str(value)


def test_the_job_reference_documents_every_key_with_its_default():
    rows = _doc_defaults()
    top = [(k, f) for k, f in job.fields() if not k.startswith(("source.", "targets[]."))]
    assert {k for k, _ in top} - set(rows) == set(), "keys the reference table lacks"
    assert set(rows) - {k for k, _ in top} - {"source", "targets"} == set(), "documented keys the job lacks"
    for key, f in top:
        if f.default is None:
            continue
        text = rows[key].strip("`\"")
        assert text == _as_doc(f.default), "%s: docs say %s, the schema %r" % (key, rows[key], f.default)


def _job(**sections):
    """A parsed job with the given sections (the paths are never opened)."""
    return job.parse_job(dict({"source": {"bvh": "walk.bvh"}, "exemplar": "exemplar", "puppet": "puppet"},
                              **sections))


def _non_default(f):
    """A value of the key's type other than its default, within its range."""
    if isinstance(f.default, bool):
        return not f.default
    if f.choices is not None:
        return next(c for c in f.choices if c != f.default)
    return f.default + 2  # odd stays odd (patch_size); every linked range has room above the default


def _set(data, dotted, value):
    *parents, leaf = dotted.split(".")
    for part in parents:
        data = data.setdefault(part, {})
    data[leaf] = value


def test_a_job_only_synthesis_key_never_reaches_the_native_synthesis_params(monkeypatch):
    # A key the schema does not link to SynthesisParams (added here, as a later job-only setting would be)
    # loads, and the renderer's native params are built without it (an unknown keyword raises there).
    monkeypatch.setitem(job.field("synthesis").schema, "job_only", job.Field(int, 3))
    from toonsynth import pipeline
    built = {}
    monkeypatch.setattr(pipeline.transfer, "TargetRenderer", lambda *a, **kw: built.update(kw))
    pipeline.target_renderer(_job(synthesis={"job_only": 9, "frame": "target", "max_voted_frames": 2}),
                             None, None, None)
    assert isinstance(built["synthesis"], _native.SynthesisParams)
    assert (built["frame_synthesis"], built["max_voted"]) == ("target", 2)


@pytest.mark.parametrize("struct", sorted({f.native[0] for _, f in LINKED}))
def test_every_key_linked_to_a_native_struct_reaches_it(struct):
    # Each linked key set to a value other than its default arrives under its struct field's name, and
    # nothing else does: the links in the schema are the list (checked against the struct itself).
    linked = [(k, f) for k, f in LINKED if f.native[0] == struct]
    data = {}
    for key, f in linked:
        _set(data, key, _non_default(f))
    got = job.native_settings(_job(**data), struct)
    assert got == {f.native[1]: _non_default(f) for _, f in linked}
    params = getattr(_native, struct)()
    for name, value in got.items():
        setattr(params, name, value)
        assert getattr(params, name) == value


def test_the_pipeline_hands_each_native_stage_its_linked_keys_and_no_job_only_key(monkeypatch, tmp_path):
    # The pipeline's own constructions: SynthesisParams, the Analyzer's RegistrationParams and the motion
    # stage's search/transfer settings carry every linked key's job value, under the struct's names, and
    # nothing of a job-only key added to the registration section or the top level.
    from toonsynth import analysis, pipeline
    monkeypatch.setitem(job.field("registration").schema, "job_only", job.Field(int, 3))
    monkeypatch.setitem(job._SCHEMA, "job_only", job.Field(bool, False))
    data = {"cache": str(tmp_path), "job_only": True, "registration": {"job_only": 9}}
    for key, f in LINKED:
        _set(data, key, _non_default(f))
    parsed = _job(**data)
    want = {}
    for key, f in LINKED:
        want.setdefault(f.native[0], {})[f.native[1]] = _non_default(f)

    built = {}
    monkeypatch.setattr(pipeline.transfer, "TargetRenderer", lambda *a, **kw: built.update(kw))
    pipeline.target_renderer(parsed, None, None, None)
    for name, value in want["SynthesisParams"].items():
        assert getattr(built["synthesis"], name) == value, name

    monkeypatch.setattr(analysis, "Analyzer", lambda puppet, **kw: kw)
    assert pipeline.job_analyzer(parsed)["registration"] == want["RegistrationParams"]

    class Renderer:  # the motion stage's inputs, and what it was asked with
        class style:
            frames, stylized_joints = np.arange(3), np.zeros((3, 2, 2))

        def stylize_motion(self, source, target, ground_travel=None, **settings):
            built["motion"] = settings
            return np.zeros((2, 2, 2)), {"body": (np.zeros((2, 1), np.int32), np.ones((2, 1)))}
    pipeline.stylized_motion(parsed, Renderer(), np.zeros((3, 2, 2)), "t", np.zeros((2, 2, 2)))
    assert built["motion"] == dict(want["SearchOptions"], **want["StyleTransferOptions"])

"""The job file: one JSON document describing an analysis and the target motions to synthesize.

Every field is checked on load: an unknown key, a wrong type or a bad value is one error naming the
file and the field (JobError). Relative paths are resolved against the job file's folder.
See docs/job-format.md for the reference.
"""
import copy
import json
import os
import sys

from .json_input import read_json

FORMAT_VERSION = 1


class JobError(ValueError):
    """A malformed job: the message names the file and the field."""


# How a job key reaches the pixels of the target frames (Field frames=): in the frames' key itself (so
# changing it re-renders frames made before, output.existing "changed"), through the analysis or the
# exported motions (whose fingerprint and joints the frames' key covers), or not at all.
FRAMES_KEY, FRAMES_ANALYSIS, FRAMES_MOTION, FRAMES_NONE = "key", "analysis", "motion", "none"
FRAMES_MARKS = (FRAMES_KEY, FRAMES_ANALYSIS, FRAMES_MOTION, FRAMES_NONE)


class Field:
    """One job key: its type(s), default, allowed values and meaning -- the one definition of a user
    parameter. The panel's properties take their defaults and ranges from here (checked by the tests),
    and `native` names the compiled struct field whose default must agree (or `native_differs` says why
    the job's default is another on purpose). `frames` (FRAMES_MARKS) says how the key reaches the target
    frames' pixels; a section's mark holds for its keys that have none. `in_key` (name, function): the
    frames' key holds only what the function makes of the value, under that name (a pattern's extension)."""

    def __init__(self, types, default=None, check=None, *, lo=None, hi=None, lo_open=False, note="",
                 choices=None, doc="", native=None, native_differs=None, frames=None, in_key=None):
        if frames is not None and frames not in FRAMES_MARKS:
            raise ValueError("frames must be one of %s, got %r" % (", ".join(FRAMES_MARKS), frames))
        self.types, self.default, self.doc = types, default, doc
        self.lo, self.hi, self.lo_open, self.choices = lo, hi, lo_open, choices
        self.native, self.native_differs = native, native_differs
        self.frames, self.in_key = frames, in_key
        self.schema = check if isinstance(check, dict) else None
        self._check = None if isinstance(check, dict) else check
        self._rule = _rule_text(lo, hi, lo_open, note, choices)

    def check(self, v):
        """True, or the reason the value is refused ("must be 1..50")."""
        if self._check is not None:
            verdict = self._check(v)
            if verdict is not True:
                return verdict
        if self.choices is not None and v not in self.choices:
            return self._rule
        if self.lo is not None and not isinstance(v, list):
            low_ok = v > self.lo if self.lo_open else v >= self.lo
            if not low_ok or (self.hi is not None and v > self.hi):
                return self._rule
        return True


def _rule_text(lo, hi, lo_open, note, choices):
    if choices is not None:
        quoted = ["'%s'" % c if isinstance(c, str) else str(c) for c in choices]
        return "must be " + (", ".join(quoted[:-1]) + " or " + quoted[-1] if len(quoted) > 1 else quoted[0])
    if lo is None:
        return ""
    if hi is None:
        text = "must be >= %g" % lo
    elif lo_open:
        text = "must be in (%g, %g]" % (lo, hi)
    else:
        text = "must be %g..%g" % (lo, hi)
    return text + (" (%s)" % note if note else "")


_MOTION = {
    "bvh": Field(str, doc="a BVH file (read with numpy by toonsynth, through Blender by the add-on)"),
    "skeleton": Field(str, doc="or a 2D skeleton NPZ (docs/skeleton-format.md)"),
    "armature": Field(str, doc="or an armature in the open .blend (the panel, headless with a .blend)"),
    "action": Field(str, doc="the armature's action (default: its current one)"),
    "frames": Field(str, doc="frame range in the motion's own frames, e.g. 1-64"),
    "skip_tpose": Field(bool, True, doc="drop the leading T-pose reference frames"),
    "name": Field(str, doc="used in {target}; default: the file name"),
}

_SCHEMA = {
    "version": Field(int, FORMAT_VERSION, choices=(FORMAT_VERSION,), frames=FRAMES_NONE,
                     doc="format version of this file"),
    "source": Field(dict, None, _MOTION, frames=FRAMES_MOTION,
                    doc="the source motion S_o the exemplar frames were painted over"),
    "targets": Field(list, None, _MOTION, frames=FRAMES_MOTION, doc="target motions T_o to synthesize"),
    "exemplar": Field(str, frames=FRAMES_ANALYSIS, doc="folder of painted, segmented source frames S_s"),
    "puppet": Field(str, frames=FRAMES_ANALYSIS, doc="the template puppet P folder"),
    "camera": Field(str, "auto", choices=("auto", "scene"), frames=FRAMES_MOTION,
                    doc="automatic orthographic side view framing all motions, or the .blend's scene camera"),
    "in_place": Field(bool, True, frames=FRAMES_MOTION,
                      doc="remove the pelvis' travel: the character walks on the spot"),
    "resolution": Field(list, [1024, 1024], lambda v: (len(v) == 2 and all(isinstance(x, int) and 16 <= x <= 16384
                                                                           for x in v))
                        or "must be [width, height], integers 16..16384", lo=16, hi=16384, frames=FRAMES_MOTION,
                        doc="output pixels"),
    "fps": Field((int, float), 24, lo=0, hi=240, lo_open=True, frames=FRAMES_MOTION,
                 doc="output frame rate; mocap is resampled to it"),
    "frame_range": Field(str, frames=FRAMES_NONE, doc="target frames to synthesize, e.g. 1-100,120; default all"),
    "N": Field(int, 4, lo=1, hi=50, native=("SearchOptions", "window_radius"), frames=FRAMES_KEY,
               doc="half window of the motion search: sub-sequences of 2N+1 poses (paper: 4)"),
    "cyclic_source": Field(bool, False, native=("SearchOptions", "cyclic_source"), frames=FRAMES_KEY,
                           doc="the source is a loop: windows wrap around its ends"),
    "split_body": Field(bool, False, native=("StyleTransferOptions", "split_body"), frames=FRAMES_KEY,
                        doc="upper and lower body matched (and their layers blended) separately"),
    "guide_weights": Field(dict, None, frames=FRAMES_KEY, check={
        "seg": Field((int, float), 2.0, lo=0, doc="weight of G_seg in the synthesis (paper: 2)"),
        "app": Field((int, float), 1.0, lo=0, doc="weight of G_app in the synthesis (paper: 1)"),
    }),
    "smoothing": Field(dict, None, frames=FRAMES_KEY, check={
        "sigma_space": Field((int, float), 5.0, lo=0, hi=100, native=("GuideOptions", "sigma_space"),
                             doc="blur of G_app in pixels within each body part: more = more boiling"),
    }),
    "foot_contacts": Field(bool, True, native=("StyleTransferOptions", "foot_contacts"), frames=FRAMES_KEY,
                           doc="keep planted feet planted after stylization"),
    # What the target frames' puppet is made of (the paper's ablation, docs/blend-render.md): the template
    # posed by the skeleton, + ARAP blend of P_d, + residual P_r, + the painted texture P_t (full).
    "blend": Field(str, "full", choices=("skeleton", "arap", "residual", "full"), frames=FRAMES_KEY,
                   doc="what the new frames' guides are made of (the paper's ablation)"),
    "registration": Field(dict, None, frames=FRAMES_ANALYSIS, check={
        # Layered ARAP registration (docs/puppet.md): pushes per pyramid level. Measured at 1024² 20
        # halves the time of the native 50 with the endpoint error still under 1 px (docs/benchmarks.md).
        "max_iterations": Field(int, 20, lo=1, hi=500, native=("RegistrationParams", "max_iterations"),
                                native_differs="half the analysis time, endpoint error still under 1 px",
                                doc="layered-ARAP pushes per pyramid level at most"),
        # Each layer first fitted to its painted layer as a whole (affine), kept as its reference shape
        # (docs/puppet.md). Off: the skeleton's start and rigid shape matching only.
        "affine_start": Field(bool, True, native=("RegistrationParams", "affine_start"),
                              doc="fit each layer to its painted layer as a whole first"),
        # A level ends when its data term stalls (stall_count) or at max_iterations, not on small pushes:
        # at 1024² (2 seeds x 6 frames) P_d + P_r 0.331 -> 0.297 px, worst layer-frame 2.31 -> 1.92 px, CPU
        # per frame 0.75-1.10 -> 1.06-1.31 s (docs/benchmarks.md).
        "stop_push": Field((int, float), 0.0, lo=0, native=("RegistrationParams", "stop_push"),
                           native_differs="the stall stop alone converges better on the hard ground truth",
                           doc="end a pyramid level once its pushes stay under this many pixels (0: only when "
                               "the match stops improving)"),
    }),
    # Guided synthesis (docs/synthesis.md). Fewer search/vote rounds and PatchMatch passes than
    # EbSynth: ToonSynth's two guides pin the texture, and frames made so look the same side by side
    # at a third of the time (docs/benchmarks.md, End to end).
    "synthesis": Field(dict, None, frames=FRAMES_KEY, check={
        "patch_size": Field(int, 5, lambda v: v >= 3 and v % 2 == 1 or "must be odd and >= 3",
                            native=("SynthesisParams", "patch_size"), doc="patch side of the guided synthesis"),
        "uniformity": Field((int, float), 3500.0, lo=0, native=("SynthesisParams", "uniformity"),
                            doc="how evenly the exemplar's texture is used (EbSynth's scale)"),
        "search_vote_iters": Field(int, 3, lo=1, hi=50, native=("SynthesisParams", "search_vote_iters"),
                                   native_differs="EbSynth's 6; two guides look the same at 3 in under half "
                                                  "the time",
                                   doc="search/vote rounds per pyramid level"),
        "patchmatch_iters": Field(int, 2, lo=1, hi=50, native=("SynthesisParams", "patchmatch_iters"),
                                  native_differs="EbSynth's 4", doc="PatchMatch passes per search"),
        "max_voted_frames": Field(int, 0, lo=0, note="0 = all 2N+1",
                                  doc="use only the heaviest voted exemplar frames (0 = all)"),
        # "rectified" is the default: turned parts keep their paint, no patch crosses layers, and each frame
        # draws its paint from the voted painted frames, so Seed and Boiling still change frames
        # (docs/synthesis.md, Rotation: detail, colour error and speed measured against "target").
        "frame": Field(str, "rectified", choices=("rectified", "target"),
                       doc="where a frame is synthesized (blend full only): each layer in the orientation of a voted painted "
                           "frame (drawn by the vote), then carried into the target (turned parts keep their paint, no patch "
                           "crosses layers), or the whole frame in the target's (the paper's)"),
    }),
    "seed": Field(int, 0, lo=0, frames=FRAMES_KEY, doc="every random choice derives from it"),
    "workers": Field(int, 0, lo=0, note="0 = all cores", frames=FRAMES_NONE,
                     doc="frames rendered at once (0 = one per CPU)"),
    "cache": Field(str, frames=FRAMES_NONE,
                   doc="where the analysed style-aware puppet is kept (default: cache/)"),
    "output": Field(dict, None, frames=FRAMES_NONE, check={
        "pattern": Field(str, "out/{target}/####.png", lambda v: "#" in v or "needs a #### frame number",
                         frames=FRAMES_KEY, in_key=("ext", lambda v: os.path.splitext(v)[1].lower()),
                         doc="{target} = target name, #### = zero-padded frame"),
        "bits": Field(int, 8, choices=(8, 16, 32), frames=FRAMES_KEY,
                      doc="PNG/TIFF 8 or 16; EXR 16 (half) or 32"),
        "guides": Field(bool, False, doc="also write G_seg and G_app per frame"),
        "overlay": Field(bool, False, doc="also write the stylized skeleton drawn over each frame"),
        "contact_sheet": Field(bool, True, doc="a PNG comparing target skeleton, baseline and result"),
        "preview": Field(bool, True, doc="an MP4 preview (needs ffmpeg)"),
        # Frames already on disk: re-render those rendered with other settings, all, or none.
        "existing": Field(str, "changed", choices=("changed", "overwrite", "keep"),
                          doc="frames already on disk: re-render changed ones, all, or none"),
    }),
}

# Keys that once were settings and no longer are: an old job file that sets one loads, with one warning
# naming the key. sigma_intensity: G_app blurs each body part with the others masked out, so the joint
# bilateral range sigma weighs only pixels of one G_seg colour (range kernel 1) and changes nothing.
RETIRED = {
    "smoothing.sigma_intensity": "no longer used: G_app blurs within each body part, where the range sigma "
                                 "has no effect; remove it",
}


def field(dotted):
    """The Field of a dotted job key ("N", "smoothing.sigma_space")."""
    schema, f = _SCHEMA, None
    for part in dotted.split("."):
        f = schema[part]
        schema = f.schema
    return f


def fields(schema=None, where=""):
    """(dotted key, Field) of every leaf key of the job (motions' keys under "source.")."""
    for key, f in (schema or _SCHEMA).items():
        name = where + key
        if f.schema is not None and f.types is dict:
            yield from fields(f.schema, name + ".")
        elif f.schema is not None:
            yield from fields(f.schema, name + "[].")
        else:
            yield name, f


def native_settings(job, struct):
    """{field: value} of the compiled struct `struct` ("SynthesisParams") from a parsed job: every job key
    the schema links to one of its fields (Field native=), under the struct's field name. The one list of
    what a job hands a native struct: job-only keys (synthesis.frame, max_voted_frames) never reach it,
    and a key linked in the schema always does."""
    out = {}
    for dotted, f in fields():
        if f.native is not None and f.native[0] == struct:
            value = job
            for part in dotted.split("."):
                value = value[part]
            out[f.native[1]] = value
    return out


def frames_mark(dotted):
    """How the job key `dotted` reaches the target frames (FRAMES_MARKS): its own mark, else its
    section's; None when neither has one."""
    schema, mark = _SCHEMA, None
    for part in dotted.replace("[]", "").split("."):
        f = schema[part]
        mark = f.frames or mark
        schema = f.schema
    return mark


def frame_key_settings(job):
    """{name: value} of every job key marked FRAMES_KEY, as the target frames' key hashes them: a marked
    key or section under its own name (a section less its keys marked otherwise), a marked key of an
    unmarked section under its own short name (output.bits as "bits"), `in_key` under its name. A key
    with no mark at all counts as marked: a forgotten mark re-renders frames, it never keeps stale ones."""
    out = {}

    def walk(schema, values, inherited, into):
        for name, f in schema.items():
            mark = f.frames or inherited
            if f.schema is not None and f.types is dict:
                if mark in (FRAMES_KEY, None):
                    into[name] = {}
                    walk(f.schema, values[name], mark, into[name])
                else:
                    walk(f.schema, values[name], mark, into)
            elif mark in (FRAMES_KEY, None) and f.schema is None:
                key, value = (name, values[name]) if f.in_key is None else (f.in_key[0], f.in_key[1](values[name]))
                if key in into:
                    raise ValueError("two job keys go into the frames' key as '%s'" % key)
                into[key] = value
    walk(_SCHEMA, job, None, out)
    return out


IMAGE_FORMATS = {".png": (8, 16), ".tif": (8, 16), ".tiff": (8, 16), ".exr": (16, 32)}


def _type_name(t):
    if isinstance(t, tuple):
        return " or ".join(_type_name(x) for x in t)
    return {str: "a string", int: "an integer", float: "a number", bool: "true/false", list: "a list",
            dict: "an object"}[t]


def _check(value, schema, where, path):
    if not isinstance(value, dict):
        raise JobError("%s: %s must be an object" % (path, where or "the job"))
    prefix = where + "." if where else ""
    for key in sorted(value):
        if prefix + key in RETIRED and key not in schema:
            print("toonsynth: %s: '%s%s' is %s" % (path, prefix, key, RETIRED[prefix + key]), file=sys.stderr,
                  flush=True)
    unknown = sorted(k for k in set(value) - set(schema) if prefix + k not in RETIRED)
    if unknown:
        raise JobError("%s: unknown key '%s%s' (known: %s)" % (
            path, prefix, unknown[0], ", ".join(sorted(schema))))
    out = {}
    for key, f in schema.items():
        name = prefix + key
        types = f.types
        if key not in value:
            if f.schema is not None and types is dict:
                out[key] = _check({}, f.schema, name, path)
            else:
                out[key] = copy.deepcopy(f.default)
            continue
        v = value[key]
        ok = isinstance(v, types) and not (isinstance(v, bool) and bool not in (types if isinstance(types, tuple) else (types,)))
        if not ok:
            raise JobError("%s: '%s' must be %s, got %s" % (path, name, _type_name(types), json.dumps(v)))
        if f.schema is not None:
            if types is list:
                if not v:
                    raise JobError("%s: '%s' is empty" % (path, name))
                out[key] = [_check(item, f.schema, "%s[%d]" % (name, i), path) for i, item in enumerate(v)]
            else:
                out[key] = _check(v, f.schema, name, path)
        else:
            verdict = f.check(v)
            if verdict is not True:
                raise JobError("%s: '%s' %s, got %s" % (path, name, verdict, json.dumps(v)))
            out[key] = v
    return out


def _resolve(base, p):
    return p if p is None or os.path.isabs(p) else os.path.normpath(os.path.join(base, p))


def _within(path, folder):
    path, folder = os.path.realpath(path), os.path.realpath(folder)
    return path == folder or path.startswith(folder.rstrip(os.sep) + os.sep)


def output_root(pattern):
    """The folder above every file the pattern can name (before any {target} or #### part)."""
    head = pattern
    for mark in ("{", "#"):
        head = head.split(mark)[0]
    return head if head.endswith(os.sep) else os.path.dirname(head)


def parse_job(data, path="<job>"):
    """Validate a job dict, fill defaults, resolve paths against the job file's folder."""
    job = _check(data, _SCHEMA, "", path)
    base = os.path.dirname(os.path.abspath(path)) if path != "<job>" else os.getcwd()
    for field in ("source", "exemplar", "puppet"):
        if job[field] is None:
            raise JobError("%s: '%s' is required" % (path, field))
    if job["targets"] is None:
        job["targets"] = []  # analysing alone needs no target; synthesize says so when there are none
    motions = [("source", job["source"])] + [("targets[%d]" % i, t) for i, t in enumerate(job["targets"])]
    for where, m in motions:
        given = [k for k in ("bvh", "skeleton", "armature") if m[k]]
        if len(given) != 1:
            raise JobError("%s: '%s' needs exactly one of bvh, skeleton, armature" % (path, where))
        for k in ("bvh", "skeleton"):
            m[k] = _resolve(base, m[k])
    for i, t in enumerate(job["targets"]):
        if not t["name"]:
            src = t["bvh"] or t["skeleton"] or t["action"] or t["armature"]
            t["name"] = os.path.splitext(os.path.basename(src))[0] if src else "target%d" % i
    names = [t["name"] for t in job["targets"]]
    if len(set(names)) != len(names):
        raise JobError("%s: 'targets' have duplicate names %s: set 'name' on each" % (path, names))
    job["exemplar"] = _resolve(base, job["exemplar"])
    job["puppet"] = _resolve(base, job["puppet"])
    out = job["output"]
    _check_pattern(out["pattern"], path)
    out["pattern"] = _resolve(base, out["pattern"])
    ext = os.path.splitext(out["pattern"])[1].lower()
    if ext not in IMAGE_FORMATS:
        raise JobError("%s: 'output.pattern' must end in .png, .tif, .tiff or .exr, got %r" % (path, out["pattern"]))
    if out["bits"] not in IMAGE_FORMATS[ext]:
        raise JobError("%s: 'output.bits' %d does not fit %s (use %s)" % (path, out["bits"], ext, IMAGE_FORMATS[ext]))
    job["cache"] = _resolve(base, job["cache"]) if job["cache"] else os.path.join(base, "cache")
    # Outputs must never land inside the inputs: nothing the job reads may be overwritten.
    inputs = [("exemplar", job["exemplar"]), ("puppet", job["puppet"])]
    inputs += [(w + "." + k, m[k]) for w, m in motions for k in ("bvh", "skeleton") if m[k]]
    out_root = output_root(out["pattern"])
    for field, inp in inputs:
        for what, p in (("output.pattern", out_root), ("cache", job["cache"])):
            if _within(p, inp) or _within(inp, p):
                raise JobError("%s: '%s' (%s) overlaps the input '%s' (%s): write outputs elsewhere"
                               % (path, what, p, field, inp))
    job["_path"] = os.path.abspath(path) if path != "<job>" else None
    return job


def load_job(path):
    """Read and validate a job file; JobError (one line, naming the file and field) on any problem."""
    return parse_job(read_json(path, JobError, "job file"), path)


def override(job, key, value, setting):
    """Set a top-level job field from the command line (e.g. --workers), checked by the job's own rule;
    JobError naming the setting when the value is out of range."""
    f = _SCHEMA[key]
    verdict = f.check(value) if isinstance(value, f.types) else "has the wrong type"
    if verdict is not True:
        raise JobError("%s %s: %s" % (setting, json.dumps(value), verdict))
    job[key] = value


def _check_pattern(pattern, path):
    """The output pattern fills only {target} (and a #### frame number): anything else is a typo."""
    from .frame_files import frame_path
    try:
        frame_path(pattern, 1, target="t")
    except KeyError as exc:
        raise JobError("%s: 'output.pattern' %r has an unknown field {%s} (known: {target})"
                       % (path, pattern, exc.args[0])) from None
    except (ValueError, IndexError, AttributeError) as exc:
        raise JobError("%s: 'output.pattern' %r is not a valid pattern (%s; write braces as {{ }})"
                       % (path, pattern, exc)) from None

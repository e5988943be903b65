"""The job file: one JSON document describing an analysis and the target motions to synthesize.

Every field is checked on load: an unknown key, a wrong type or a bad value is one error naming the
file and the field (JobError). Relative paths are resolved against the job file's folder.
See docs/job-format.md for the reference.
"""
import json
import os

from .json_input import read_json

FORMAT_VERSION = 1


class JobError(ValueError):
    """A malformed job: the message names the file and the field."""


# field -> (type(s), default, validator or None). A nested dict is a sub-schema.
_MOTION = {
    "bvh": (str, None, None),            # a BVH file (imported through Blender)
    "skeleton": (str, None, None),       # or a 2D skeleton NPZ (docs/skeleton-format.md)
    "armature": (str, None, None),       # an armature in the open .blend (UI / headless with a .blend)
    "action": (str, None, None),
    "frames": (str, None, None),         # frame range in the motion's own frames, e.g. "1-64"
    "skip_tpose": (bool, True, None),
    "name": (str, None, None),
}

_SCHEMA = {
    "version": (int, FORMAT_VERSION, lambda v: v == FORMAT_VERSION or "must be %d" % FORMAT_VERSION),
    "source": (dict, None, _MOTION),
    "targets": (list, None, _MOTION),
    "exemplar": (str, None, None),
    "puppet": (str, None, None),
    "camera": (str, "auto", lambda v: v in ("auto", "scene") or "must be 'auto' or 'scene'"),
    "in_place": (bool, True, None),      # remove the pelvis' travel: the character walks on the spot
    "resolution": (list, [1024, 1024], lambda v: (len(v) == 2 and all(isinstance(x, int) and 16 <= x <= 16384 for x in v))
                   or "must be [width, height], integers 16..16384"),
    "fps": ((int, float), 24, lambda v: 0 < v <= 240 or "must be in (0, 240]"),
    "frame_range": (str, None, None),    # target frames to synthesize, e.g. "1-100,120"; default all
    "N": (int, 4, lambda v: 1 <= v <= 50 or "must be 1..50"),
    "cyclic_source": (bool, False, None),  # the source is a loop: windows wrap around its ends
    "split_body": (bool, False, None),     # upper and lower body matched (and their layers blended) separately
    "guide_weights": (dict, None, {
        "seg": ((int, float), 2.0, lambda v: v >= 0 or "must be >= 0"),
        "app": ((int, float), 1.0, lambda v: v >= 0 or "must be >= 0"),
    }),
    "smoothing": (dict, None, {
        "sigma_space": ((int, float), 5.0, lambda v: 0 <= v <= 100 or "must be 0..100"),
        "sigma_intensity": ((int, float), 1.0, lambda v: 0 < v <= 255 or "must be in (0, 255]"),
    }),
    "foot_contacts": (bool, True, None),
    # What the target frames' puppet is made of (the paper's ablation, docs/blend-render.md): the template
    # posed by the skeleton, + ARAP blend of P_d, + residual P_r, + the painted texture P_t (full).
    "blend": (str, "full", lambda v: v in ("skeleton", "arap", "residual", "full")
              or "must be 'skeleton', 'arap', 'residual' or 'full'"),
    # Layered ARAP registration (docs/puppet.md): pushes per pyramid level. 20 instead of the native 50:
    # measured at 1024² it halves the time with the endpoint error still under 1 px (docs/benchmarks.md).
    "registration": (dict, None, {
        "max_iterations": (int, 20, lambda v: 1 <= v <= 500 or "must be 1..500"),
        # Each layer first fitted to its painted layer as a whole (affine), kept as its reference shape
        # (docs/puppet.md). Off: the skeleton's start and rigid shape matching only.
        "affine_start": (bool, True, None),
    }),
    # Guided synthesis (docs/synthesis.md). Fewer search/vote rounds (3, EbSynth 6) and PatchMatch
    # passes (2, EbSynth 4) than EbSynth: ToonSynth's two guides pin the texture, and frames made so look
    # the same side by side at a third of the time (docs/benchmarks.md, End to end).
    "synthesis": (dict, None, {
        "patch_size": (int, 5, lambda v: v >= 3 and v % 2 == 1 or "must be odd and >= 3"),
        "uniformity": ((int, float), 3500.0, lambda v: v >= 0 or "must be >= 0"),
        "search_vote_iters": (int, 3, lambda v: 1 <= v <= 50 or "must be 1..50"),
        "patchmatch_iters": (int, 2, lambda v: 1 <= v <= 50 or "must be 1..50"),
        "max_voted_frames": (int, 0, lambda v: v >= 0 or "must be >= 0 (0 = all 2N+1)"),
    }),
    "seed": (int, 0, lambda v: v >= 0 or "must be >= 0"),
    "workers": (int, 0, lambda v: v >= 0 or "must be >= 0 (0 = all cores)"),
    "cache": (str, None, None),
    "output": (dict, None, {
        "pattern": (str, "out/{target}/####.png", lambda v: "#" in v or "needs a #### frame number"),
        "bits": (int, 8, lambda v: v in (8, 16, 32) or "must be 8, 16 or 32"),
        "guides": (bool, False, None),
        "overlay": (bool, False, None),
        "contact_sheet": (bool, True, None),
        "preview": (bool, True, None),
        # Frames already on disk: re-render those rendered with other settings, all, or none.
        "existing": (str, "changed", lambda v: v in ("changed", "overwrite", "keep")
                     or "must be 'changed', 'overwrite' or 'keep'"),
    }),
}

IMAGE_FORMATS = {".png": (8, 16), ".tif": (8, 16), ".tiff": (8, 16), ".exr": (16, 32)}


def _type_name(t):
    if isinstance(t, tuple):
        return " or ".join(_type_name(x) for x in t)
    return {str: "a string", int: "an integer", float: "a number", bool: "true/false", list: "a list",
            dict: "an object"}[t]


def _check(value, schema, where, path):
    if not isinstance(value, dict):
        raise JobError("%s: %s must be an object" % (path, where or "the job"))
    unknown = sorted(set(value) - set(schema))
    if unknown:
        raise JobError("%s: unknown key '%s%s' (known: %s)" % (
            path, where + "." if where else "", unknown[0], ", ".join(sorted(schema))))
    out = {}
    for key, (types, default, check) in schema.items():
        name = (where + "." if where else "") + key
        if key not in value:
            if isinstance(check, dict) and types is dict:
                out[key] = _check({}, check, name, path)
            else:
                out[key] = default
            continue
        v = value[key]
        ok = isinstance(v, types) and not (isinstance(v, bool) and bool not in (types if isinstance(types, tuple) else (types,)))
        if not ok:
            raise JobError("%s: '%s' must be %s, got %s" % (path, name, _type_name(types), json.dumps(v)))
        if isinstance(check, dict):
            if types is list:
                if not v:
                    raise JobError("%s: '%s' is empty" % (path, name))
                out[key] = [_check(item, check, "%s[%d]" % (name, i), path) for i, item in enumerate(v)]
            else:
                out[key] = _check(v, check, name, path)
        else:
            if check is not None:
                verdict = check(v)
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
    types, _, check = _SCHEMA[key]
    verdict = check(value) if isinstance(value, types) else "has the wrong type"
    if verdict is not True:
        raise JobError("%s %s: %s" % (setting, json.dumps(value), verdict))
    job[key] = value


def _check_pattern(pattern, path):
    """The output pattern fills only {target} (and a #### frame number): anything else is a typo."""
    from .frames import frame_path
    try:
        frame_path(pattern, 1, target="t")
    except KeyError as exc:
        raise JobError("%s: 'output.pattern' %r has an unknown field {%s} (known: {target})"
                       % (path, pattern, exc.args[0])) from None
    except (ValueError, IndexError, AttributeError) as exc:
        raise JobError("%s: 'output.pattern' %r is not a valid pattern (%s; write braces as {{ }})"
                       % (path, pattern, exc)) from None

"""The product's main job: analyse a style exemplar once, synthesize target motions to image sequences.

    analyze(job)     -> the style-aware puppet in the job's cache (reused while its inputs are unchanged)
    synthesize(job)  -> for every target and frame: the hand-colored frame T_s(k) (+ optional guides,
                        skeleton overlay), a contact sheet and a preview movie (these two only when
                        the run covers the target's whole range)
    finalize(job)    -> after rendering in chunks: every target's contact sheet and preview movie
    JobSession(job)  -> what those share: the job's motions, analysed puppet and renderer, for a caller
                        that renders frames its own way (scripts/ablation)

Target frames are independent: any frame range can be rendered on any machine, frames already on
disk are skipped when they were rendered with the same settings (a key per frame in the job's cache;
each frame is written under a temporary name and renamed), the motion stage of each target is cached
beside the analysis for the next chunk, and frames run on worker
threads (the native stages release the GIL). Every random choice derives from the job's seed and the
frame number, so the same job gives byte-identical frames whatever the number of workers.
"""
import concurrent.futures
import hashlib
import io
import json
import os
import re
import sys

import numpy as np

from . import _native, analysis, frame_files, job_motions, outputs, transfer
from .atomic_file import write_atomic
from .cpus import worker_count
from .drawing_guides import render_guide
from .job import frame_key_settings, native_settings


class PipelineError(ValueError):
    pass


def _cancelled(cancel):
    return cancel is not None and cancel.is_set()


def _prepare_motions(job):
    # Inside Blender the headless entry point has exported the motions already.
    if "bpy" not in sys.modules:
        if job_motions.needs_blender(job):
            job_motions.export_with_blender(job, job["_path"])
        elif job_motions.needs_export(job):
            job_motions.export_without_blender(job)
    return job_motions.load_motions(job)


def analyze(job, force=False, frames=None, progress=None, cancel=None):
    """Build or reuse the style-aware puppet of the job; returns the analysis cache folder."""
    return _analyze(job, _prepare_motions(job), job_analyzer(job), force=force, frames=frames, progress=progress,
                    cancel=cancel)


def _analyze(job, skels, analyzer, force=False, frames=None, progress=None, cancel=None):
    only = set(frame_files.parse_frame_range(frames)) if frames else None
    cache = os.path.join(job["cache"], "style_puppet")
    return analysis.analyze(job["puppet"], job["exemplar"], skels["source"].joints, cache,
                            workers=job["workers"], force=force, only_frames=only, analyzer=analyzer,
                            progress=progress, cancel=cancel)


def job_analyzer(job):
    """The job's template puppet prepared for analysis with the job's registration settings."""
    return analysis.Analyzer(job["puppet"], registration=native_settings(job, "RegistrationParams"))


def frame_seed(seed, target_name, frame):
    """Per-frame seed from the job seed: independent of which worker renders the frame."""
    h = hashlib.sha256(("%d/%s/%d" % (seed, target_name, frame)).encode()).digest()
    return int.from_bytes(h[:8], "little") & ((1 << 63) - 1)


def target_renderer(job, analyzer, style, painted):
    """The job's TargetRenderer: its G_app smoothing, and its synthesis settings and guide weights as the
    native SynthesisParams every frame starts from (each frame then gets its own seed, frame_seed)."""
    synthesis = _native.SynthesisParams(**native_settings(job, "SynthesisParams"))
    synthesis.guide_weights = [job["guide_weights"]["seg"], job["guide_weights"]["app"]]
    return transfer.TargetRenderer(analyzer, style, painted, sigma_space=job["smoothing"]["sigma_space"],
                                   synthesis=synthesis, max_voted=job["synthesis"]["max_voted_frames"] or None,
                                   frame_synthesis=job["synthesis"]["frame"])


class JobSession:
    """What every target of a job shares: its motions (`skels`: "source" and "target <name>"), the
    analysed style-aware puppet (`cache`, `style`) and the renderer built on them (`renderer`), one read
    of each whichever targets and frames follow. Building one exports the motions when needed and
    analyses the job (reusing its cache), as synthesize() does; a frame k of a target is then rendered
    as synthesize() renders it: `stylized, votes = session.motion(target)`, then the renderer's
    frame_vote(votes, k) and render_frame(..., frame_seed(job["seed"], name, k + 1), mode=job["blend"])."""

    def __init__(self, job, cancel=None):
        self.job = job
        self.skels = _prepare_motions(job)
        analyzer = job_analyzer(job)
        self.cache = _analyze(job, self.skels, analyzer, cancel=cancel)
        self.style = analysis.StylePuppet(self.cache, analyzer)
        painted = analysis.exemplar_frames(job["exemplar"], analyzer.layer_names, len(self.skels["source"].joints))
        self.renderer = target_renderer(job, analyzer, self.style, painted)

    def targets(self, names):
        """The job's targets, or those named (an error naming the unknown ones)."""
        job = self.job
        wanted = job["targets"] if not names else [t for t in job["targets"] if t["name"] in names]
        if names and len(wanted) != len(set(names)):
            known = [t["name"] for t in job["targets"]]
            raise PipelineError("%s: no target named %s (targets: %s)" % (
                job["_path"] or "job", ", ".join(sorted(set(names) - set(known))), ", ".join(known)))
        return wanted

    def motion(self, target):
        """The motion stage of a target (stylized T_p, votes), cached beside the analysis: every chunk
        of the target reads what the first run computed."""
        tskel = self.skels["target " + target["name"]]
        return stylized_motion(self.job, self.renderer, self.skels["source"].joints, target["name"], tskel.joints,
                               job_motions.ground_travel(tskel))


MOTION_CACHE_VERSION = 2


_NATIVE_DIGEST = []


def _native_stamp():
    """The compiled module's content hash (the motion stage is native code): the same on every node
    that runs the same build, wherever and whenever it was copied."""
    if not _NATIVE_DIGEST:
        h = hashlib.sha256()
        with open(_native.__file__, "rb") as f:
            for block in iter(lambda: f.read(1 << 20), b""):
                h.update(block)
        _NATIVE_DIGEST.append(h.hexdigest())
    return _NATIVE_DIGEST[0]


def motion_cache_path(job, target_name):
    safe = re.sub(r"[^A-Za-z0-9_.-]", "_", target_name)
    return os.path.join(job["cache"], "motion", "%s-%s.npz" % (safe, hashlib.sha256(target_name.encode()).hexdigest()[:8]))


def stylized_motion(job, renderer, source, target_name, target_joints, ground_travel=None):
    """renderer.stylize_motion of one target -> (stylized T_p, votes), reused from the cache when its
    inputs are unchanged (the key covers every argument, S_o, the analysed S_p and the native module),
    else computed and kept."""
    params = dict(native_settings(job, "SearchOptions"), **native_settings(job, "StyleTransferOptions"))
    arrays = [np.asarray(a, np.float64) for a in (source, renderer.style.frames, renderer.style.stylized_joints,
                                                  target_joints)]
    if ground_travel is not None:
        arrays.append(np.asarray(ground_travel, np.float64))
    h = hashlib.sha256(json.dumps({"version": MOTION_CACHE_VERSION, "params": params, "native": _native_stamp(),
                                   "shapes": [a.shape for a in arrays]}, sort_keys=True).encode())
    for a in arrays:
        h.update(np.ascontiguousarray(a).tobytes())
    key = h.hexdigest()
    path = motion_cache_path(job, target_name)
    try:
        with np.load(path, allow_pickle=False) as z:
            if str(z["key"]) == key:
                return z["stylized"], {str(p): (z["vote_source_" + str(p)], z["vote_weight_" + str(p)])
                                       for p in z["vote_parts"]}
    except (OSError, KeyError, ValueError):
        pass
    stylized, votes = renderer.stylize_motion(arrays[0], arrays[3], ground_travel=ground_travel, **params)
    os.makedirs(os.path.dirname(path), exist_ok=True)
    per_part = {}
    for part, (vs, vw) in votes.items():
        per_part["vote_source_" + part], per_part["vote_weight_" + part] = vs, vw
    # Made in memory first: a disk that refuses the write then fails one plain file write (numpy's zip
    # writer left half-closed on a failed write reports a second error when it is collected).
    data = io.BytesIO()
    np.savez(data, key=np.array(key), stylized=stylized, vote_parts=np.array(sorted(votes)), **per_part)

    def write(tmp):
        with open(tmp, "wb") as f:
            f.write(data.getvalue())
    try:
        write_atomic(path, write)
    except OSError as exc:
        raise PipelineError("cache: cannot write the motion stage of target '%s' to '%s' (%s)"
                            % (target_name, path, exc.strerror or exc)) from None
    return stylized, votes


def prepare_targets(job, targets=None, cancel=None):
    """Analysis plus the motion stage of every (named) target, into the cache: what a render farm's
    analysis task runs once so that its chunks only render. Returns the target names."""
    session = JobSession(job, cancel=cancel)
    wanted = session.targets(targets)
    for t in wanted:
        session.motion(t)
    return [t["name"] for t in wanted]


def target_frames(requested, count, target, setting):
    """The frames of a target to render: `requested` (a range text, or None = all) clamped to the
    target's frames 1..count, so one range (or one farm chunk) can span targets of different lengths.
    Frames before the first are an error naming the target and the setting."""
    try:
        wanted = frame_files.parse_frame_range(requested) if requested else list(range(1, count + 1))
    except frame_files.FrameRangeError as exc:
        raise PipelineError("%s: %s" % (setting, exc)) from None
    early = [f for f in wanted if f < 1]
    if early:
        raise PipelineError("%s: target '%s': frames %s are before its first frame 1 (frames 1-%d)"
                            % (setting, target, frame_files._compact(early), count))
    return [f for f in wanted if f <= count]


def synthesize(job, frames=None, targets=None, progress=None, cancel=None):
    """Render the job's targets (all, or those named); returns {target name: [written frame paths]}.

    `frames` (or the job's frame_range) is clamped to each target's length. The contact sheet and the
    preview movie are written only by a run that covers the target's whole range (the job's
    frame_range, or all frames): a chunk never replaces them with its own frames; `finalize` writes
    them after the chunks."""
    if not job["targets"]:
        raise PipelineError("%s: 'targets' is empty or missing: nothing to synthesize (analyze needs none)"
                            % (job["_path"] or "job"))
    session = JobSession(job, cancel=cancel)
    renderer = session.renderer
    wanted = session.targets(targets)
    out_cfg = job["output"]
    keys_dir = os.path.join(job["cache"], "frame_keys")
    written = {}
    for ti, t in enumerate(wanted):
        tskel = session.skels["target " + t["name"]]
        n = len(tskel.joints)
        # Frame numbers in file names start at 1, like Blender's.
        whole = target_frames(job["frame_range"], n, t["name"], "frame_range")
        chosen = whole if frames is None else target_frames(frames, n, t["name"], "--frames")
        if not chosen:
            print("toonsynth: target '%s' has %d frames: nothing of %s to render" % (t["name"], n, frames or
                  job["frame_range"]), file=sys.stderr, flush=True)
            written[t["name"]] = []
            continue
        stylized, votes = session.motion(t)
        target_key = _target_key(job, session.cache, session.skels["source"].joints, tskel.joints, t["name"])
        key_of = lambda f, tk=target_key: frame_key(tk, f)
        todo = frame_files.frames_to_do(out_cfg["pattern"], chosen, key_of=key_of, existing=out_cfg["existing"],
                                         keys_dir=keys_dir, target=t["name"])
        _prepare_output_folder(out_cfg["pattern"], t["name"], todo)
        done = [0]

        def render(f):
            if _cancelled(cancel):
                raise _native.Cancelled("cancelled")
            k = f - 1
            voted, layer_weights = renderer.frame_vote(votes, k)
            image, g = renderer.render_frame(voted, stylized[k], frame_seed(job["seed"], t["name"], f), mode=job["blend"],
                                             layer_weights=layer_weights, cancel=cancel)
            path = frame_files.frame_path(out_cfg["pattern"], f, target=t["name"])
            extra = {}
            if out_cfg["guides"]:
                extra["seg"] = g["seg"]
                extra["app"] = g["app"]
            if out_cfg["overlay"]:
                extra["overlay"] = _overlay(image, stylized[k], tskel)
            for name, img in extra.items():
                base, ext = os.path.splitext(path)
                outputs.write_frame("%s.%s%s" % (base, name, ext), img, out_cfg["bits"], announce=False)
            # The key before the announcement: a frame reported saved is known to match these settings.
            outputs.write_frame(path, image, out_cfg["bits"], announce=False)
            frame_files.write_frame_key(path, key_of(f), keys_dir)
            outputs.announce_saved(path)
            return f

        workers = worker_count(job["workers"])
        with concurrent.futures.ThreadPoolExecutor(max_workers=max(1, min(workers, len(todo) or 1))) as pool:
            futures = [pool.submit(render, f) for f in todo]
            try:
                for fut in concurrent.futures.as_completed(futures):
                    fut.result()
                    done[0] += 1
                    if progress:
                        # Counted over the frames asked for: a resumed run says "46 of 49", not "1 of 4".
                        progress((ti + done[0] / max(1, len(todo))) / len(wanted),
                                 "%s: frame %d of %d" % (t["name"], len(chosen) - len(todo) + done[0], len(chosen)))
            except BaseException:
                if cancel is not None:
                    cancel.set()
                for fu in futures:
                    fu.cancel()
                raise
        paths = [frame_files.frame_path(out_cfg["pattern"], f, target=t["name"]) for f in chosen]
        written[t["name"]] = paths
        if set(chosen) >= set(whole):
            _target_summary(session, t, whole, votes)
    return written


def finalize(job, targets=None, cancel=None):
    """After a job's frames were rendered in chunks: each target's contact sheet and preview movie over
    its whole range. An error names the target and its frames not rendered yet. Returns the targets."""
    session = JobSession(job, cancel=cancel)
    wanted = session.targets(targets)
    pattern = job["output"]["pattern"]
    for t in wanted:
        n = len(session.skels["target " + t["name"]].joints)
        whole = target_frames(job["frame_range"], n, t["name"], "frame_range")
        missing = frame_files.frames_to_do(pattern, whole, target=t["name"])
        if missing:
            raise PipelineError("target '%s': frames %s are not rendered yet (of %s); render them, then finalize"
                                % (t["name"], frame_files._compact(missing), frame_files._compact(whole)))
    for t in wanted:
        n = len(session.skels["target " + t["name"]].joints)
        _target_summary(session, t, target_frames(job["frame_range"], n, t["name"], "frame_range"), session.motion(t)[1])
    return [t["name"] for t in wanted]


def _target_summary(session, t, whole, votes):
    """The contact sheet and the preview movie of one target's whole range (every frame on disk)."""
    job, out_cfg = session.job, session.job["output"]
    paths = [frame_files.frame_path(out_cfg["pattern"], f, target=t["name"]) for f in whole]
    if not whole:
        return
    if out_cfg["contact_sheet"]:
        _contact_sheet(session.renderer, whole, votes, session.skels["target " + t["name"]], paths)
    if out_cfg["preview"] and all(os.path.exists(p) for p in paths):
        outputs.preview_movie(paths, os.path.join(os.path.dirname(paths[0]), "preview.mp4"), job["fps"])


def _target_key(job, cache, source_joints, target_joints, target_name):
    """Fingerprint of everything a target's frames are made from: the analysis (which covers the
    exemplar, puppet, source poses and registration), both motions, the target's name and the job keys
    marked FRAMES_KEY (the style settings, seed and file format)."""
    stamp = os.path.join(cache, "analysis", "fingerprint.txt")
    with open(stamp, encoding="ascii") as f:
        analysis_digest = f.read().strip()
    h = hashlib.sha256(analysis_digest.encode())
    for joints in (source_joints, target_joints):
        a = np.ascontiguousarray(joints, np.float64)
        h.update(repr(a.shape).encode() + a.tobytes())
    # The job keys the schema marks as changing the frames (Field frames=), with the file format.
    fields = frame_key_settings(job)
    fields.update(target=target_name)
    h.update(json.dumps(fields, sort_keys=True).encode())
    return h.hexdigest()


def frame_key(target_key, frame):
    """The key a frame is stored with: the target's fingerprint and the frame number."""
    return hashlib.sha256(("%s/%d" % (target_key, frame)).encode()).hexdigest()


def _prepare_output_folder(pattern, target, todo):
    """Create the target's output folder (a clear error when it cannot be) and clear temporaries a
    killed run left behind for the frames about to be rendered."""
    import glob
    folder = os.path.dirname(frame_files.frame_path(pattern, 1, target=target))
    try:
        os.makedirs(folder, exist_ok=True)
    except OSError as exc:
        raise PipelineError("output.pattern: cannot create the output folder '%s' (%s)"
                            % (folder, exc.strerror or exc)) from None
    if not os.access(folder, os.W_OK):
        raise PipelineError("output.pattern: the output folder '%s' is not writable" % folder)
    for f in todo:
        for stale in glob.glob(glob.escape(frame_files.frame_path(pattern, f, target=target)) + ".tmp*"):
            # Another chunk may be writing the same frame right now: only a gone writer's file goes.
            if frame_files.abandoned_temporary(stale):
                try:
                    os.remove(stale)
                except FileNotFoundError:
                    pass


def _overlay(image, joints, skel):
    """The synthesized frame with its stylized skeleton drawn over it."""
    guide = render_guide(joints, skel.names, skel.parents, skel.width, skel.height)
    img = outputs.to_float(np.asarray(image))
    rgb = img[..., :3] * img[..., 3:4] + (1 - img[..., 3:4])
    g = outputs.to_float(guide)
    a = (np.abs(g[..., :3] - 1.0).sum(axis=2, keepdims=True) > 0.05).astype(np.float32)
    return np.concatenate([rgb * (1 - a) + g[..., :3] * a, np.ones_like(a)], axis=2)


def _contact_sheet(renderer, chosen, votes, tskel, paths, columns=8):
    """Rows: target skeleton, skeleton-only baseline (template stretched onto the skeleton), ToonSynth."""
    picks = sorted(set(np.linspace(0, len(chosen) - 1, min(columns, len(chosen))).round().astype(int)))
    skel_row, base_row, ours_row = [], [], []
    for c in picks:
        k = chosen[c] - 1
        skel_row.append(render_guide(tskel.joints[k], tskel.names, tskel.parents, tskel.width, tskel.height,
                                     label="%d" % chosen[c]))
        voted, layer_weights = renderer.frame_vote(votes, k)
        base_row.append(renderer.guides(voted, tskel.joints[k], mode="skeleton", layer_weights=layer_weights)["rgba"])
        ours_row.append(_native.read_image(paths[c]))
    root = os.path.dirname(paths[0])
    outputs.contact_sheet([("target skeleton", skel_row), ("skeleton only", base_row), ("ToonSynth", ours_row)],
                          os.path.join(root, "contact_sheet.png"))

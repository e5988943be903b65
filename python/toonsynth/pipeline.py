"""The product's main job: analyse a style exemplar once, synthesize target motions to image sequences.

    analyze(job)     -> the style-aware puppet in the job's cache (reused while its inputs are unchanged)
    synthesize(job)  -> for every target and frame: the hand-colored frame T_s(k) (+ optional guides,
                        skeleton overlay), a contact sheet and a preview movie

Target frames are independent: any frame range can be rendered on any machine, frames already on
disk are skipped (each is written under a temporary name and renamed), and frames run on worker
threads (the native stages release the GIL). Every random choice derives from the job's seed and the
frame number, so the same job gives byte-identical frames whatever the number of workers.
"""
import concurrent.futures
import hashlib
import os

import numpy as np

from . import _native, analysis, frames as frame_ranges, motions, outputs, transfer
from .drawing_guides import render_guide


class PipelineError(ValueError):
    pass


def _cancelled(cancel):
    return cancel is not None and cancel.is_set()


def _prepare_motions(job):
    if motions.needs_blender(job) and "bpy" not in __import__("sys").modules:
        motions.export_with_blender(job, job["_path"])
    return motions.load_motions(job)


def analyze(job, force=False, frames=None, progress=None, cancel=None):
    """Build or reuse the style-aware puppet of the job; returns the analysis cache folder."""
    return _analyze(job, _prepare_motions(job), analysis.Analyzer(job["puppet"], registration=job["registration"]),
                    force=force, frames=frames, progress=progress, cancel=cancel)


def _analyze(job, skels, analyzer, force=False, frames=None, progress=None, cancel=None):
    only = set(frame_ranges.parse_frame_range(frames)) if frames else None
    cache = os.path.join(job["cache"], "style_puppet")
    return analysis.analyze(job["puppet"], job["exemplar"], skels["source"].joints, cache,
                            workers=job["workers"], force=force, only_frames=only,
                            registration=job["registration"], analyzer=analyzer,
                            progress=progress, cancel=cancel)


def frame_seed(seed, target_name, frame):
    """Per-frame seed from the job seed: independent of which worker renders the frame."""
    h = hashlib.sha256(("%d/%s/%d" % (seed, target_name, frame)).encode()).digest()
    return int.from_bytes(h[:8], "little") & ((1 << 63) - 1)


def synthesize(job, frames=None, targets=None, progress=None, cancel=None):
    """Render the job's targets (all, or those named); returns {target name: [written frame paths]}."""
    if not job["targets"]:
        raise PipelineError("%s: 'targets' is empty or missing: nothing to synthesize (analyze needs none)"
                            % (job["_path"] or "job"))
    # One prepared puppet and one read of the motions serve both the analysis check and the rendering.
    skels = _prepare_motions(job)
    analyzer = analysis.Analyzer(job["puppet"], registration=job["registration"])
    cache = _analyze(job, skels, analyzer, cancel=cancel)
    style = analysis.StylePuppet(cache, analyzer)
    painted = analysis.exemplar_frames(job["exemplar"], analyzer.layer_names, len(skels["source"].joints))
    renderer = transfer.TargetRenderer(analyzer, style, painted, sigma_space=job["smoothing"]["sigma_space"],
                                       guide_weights=(job["guide_weights"]["seg"], job["guide_weights"]["app"]),
                                       seed=job["seed"], max_voted=job["synthesis"]["max_voted_frames"] or None)
    renderer.synthesis_params = {k: v for k, v in job["synthesis"].items() if k != "max_voted_frames"}
    wanted = job["targets"] if not targets else [t for t in job["targets"] if t["name"] in targets]
    if targets and len(wanted) != len(set(targets)):
        known = [t["name"] for t in job["targets"]]
        raise PipelineError("%s: no target named %s (targets: %s)" % (
            job["_path"] or "job", ", ".join(sorted(set(targets) - set(known))), ", ".join(known)))
    out_cfg = job["output"]
    written = {}
    for ti, t in enumerate(wanted):
        tskel = skels["target " + t["name"]]
        stylized, vote_src, vote_w = renderer.stylize_motion(skels["source"].joints, tskel.joints,
                                                             window_radius=job["N"],
                                                             foot_contacts=job["foot_contacts"])
        n = len(tskel.joints)
        # Frame numbers in file names start at 1, like Blender's.
        all_frames = list(range(1, n + 1))
        chosen = frame_ranges.parse_frame_range(frames or job["frame_range"], all_frames)
        todo = frame_ranges.frames_to_do(out_cfg["pattern"], chosen, target=t["name"])
        _prepare_output_folder(out_cfg["pattern"], t["name"], todo)
        done = [0]

        def render(f):
            if _cancelled(cancel):
                raise _native.Cancelled("cancelled")
            k = f - 1
            voted = transfer.painted_vote(vote_src[k], vote_w[k], style.frames, renderer.max_voted)
            g = renderer.guides(voted, stylized[k], mode=job["blend"])
            image = renderer.synthesize(voted, g, frame_seed(job["seed"], t["name"], f), cancel=cancel)
            path = frame_ranges.frame_path(out_cfg["pattern"], f, target=t["name"])
            extra = {}
            if out_cfg["guides"]:
                extra["seg"] = g["seg"]
                extra["app"] = g["app"]
            if out_cfg["overlay"]:
                extra["overlay"] = _overlay(image, stylized[k], tskel)
            for name, img in extra.items():
                base, ext = os.path.splitext(path)
                outputs.write_frame("%s.%s%s" % (base, name, ext), img, out_cfg["bits"], announce=False)
            outputs.write_frame(path, image, out_cfg["bits"])
            return f

        workers = job["workers"] or os.cpu_count() or 1
        with concurrent.futures.ThreadPoolExecutor(max_workers=max(1, min(workers, len(todo) or 1))) as pool:
            futures = [pool.submit(render, f) for f in todo]
            try:
                for fut in concurrent.futures.as_completed(futures):
                    fut.result()
                    done[0] += 1
                    if progress:
                        progress((ti + done[0] / max(1, len(todo))) / len(wanted),
                                 "%s: frame %d of %d" % (t["name"], done[0], len(todo)))
            except BaseException:
                if cancel is not None:
                    cancel.set()
                for fu in futures:
                    fu.cancel()
                raise
        paths = [frame_ranges.frame_path(out_cfg["pattern"], f, target=t["name"]) for f in chosen]
        written[t["name"]] = paths
        if out_cfg["contact_sheet"]:
            _contact_sheet(renderer, chosen, vote_src, vote_w, tskel, paths, style)
        if out_cfg["preview"] and all(os.path.exists(p) for p in paths):
            root = os.path.dirname(paths[0])
            outputs.preview_movie(paths, os.path.join(root, "preview.mp4"), job["fps"])
    return written


def _prepare_output_folder(pattern, target, todo):
    """Create the target's output folder (a clear error when it cannot be) and clear temporaries a
    killed run left behind for the frames about to be rendered."""
    import glob
    folder = os.path.dirname(frame_ranges.frame_path(pattern, 1, target=target))
    try:
        os.makedirs(folder, exist_ok=True)
    except OSError as exc:
        raise PipelineError("output.pattern: cannot create the output folder '%s' (%s)"
                            % (folder, exc.strerror or exc)) from None
    if not os.access(folder, os.W_OK):
        raise PipelineError("output.pattern: the output folder '%s' is not writable" % folder)
    for f in todo:
        for stale in glob.glob(glob.escape(frame_ranges.frame_path(pattern, f, target=target)) + ".tmp*"):
            os.remove(stale)


def _overlay(image, joints, skel):
    """The synthesized frame with its stylized skeleton drawn over it."""
    guide = render_guide(joints, skel.names, skel.parents, skel.width, skel.height)
    img = outputs.to_float(np.asarray(image))
    rgb = img[..., :3] * img[..., 3:4] + (1 - img[..., 3:4])
    g = outputs.to_float(guide)
    a = (np.abs(g[..., :3] - 1.0).sum(axis=2, keepdims=True) > 0.05).astype(np.float32)
    return np.concatenate([rgb * (1 - a) + g[..., :3] * a, np.ones_like(a)], axis=2)


def _contact_sheet(renderer, chosen, vote_src, vote_w, tskel, paths, style, columns=8):
    """Rows: target skeleton, skeleton-only baseline (template stretched onto the skeleton), ToonSynth."""
    picks = sorted(set(np.linspace(0, len(chosen) - 1, min(columns, len(chosen))).round().astype(int)))
    skel_row, base_row, ours_row = [], [], []
    for c in picks:
        k = chosen[c] - 1
        skel_row.append(render_guide(tskel.joints[k], tskel.names, tskel.parents, tskel.width, tskel.height,
                                     label="%d" % chosen[c]))
        voted = transfer.painted_vote(vote_src[k], vote_w[k], style.frames, renderer.max_voted)
        base_row.append(renderer.guides(voted, tskel.joints[k], mode="skeleton")["rgba"])
        ours_row.append(_native.read_image(paths[c]))
    root = os.path.dirname(paths[0])
    outputs.contact_sheet([("target skeleton", skel_row), ("skeleton only", base_row), ("ToonSynth", ours_row)],
                          os.path.join(root, "contact_sheet.png"))

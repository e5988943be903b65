"""The `toonsynth` command: analyze a style exemplar once, synthesize target motions from it.

Exit status 0 on success, 1 on bad input or a failed write (one line on stderr naming the file or
setting), 2 on bad usage, 130 when interrupted (SIGINT, SIGTERM). Frames are announced on stdout as
`Saved: '<path>'`. The headless Blender entry (addon/toonsynth/headless.py) runs run_job too.
"""
import argparse
import os
import signal
import sys


def _parser():
    p = argparse.ArgumentParser(prog="toonsynth", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="verb", required=True)

    def common(sp):
        sp.add_argument("job", help="job file (JSON, docs/job-format.md)")
        sp.add_argument("--workers", type=int, default=None,
                        help="frames at once, >= 0 (default: the job's, 0 = all cores)")
        sp.add_argument("--quiet", action="store_true", help="no progress lines on stderr")

    a = sub.add_parser("analyze", help="build (or reuse) the style-aware puppet of the job's exemplar")
    common(a)
    a.add_argument("--force", action="store_true", help="re-analyse even when the cache is up to date")
    a.add_argument("--frames", help="only these exemplar frames, e.g. 3,7 (re-run after fixing a frame)")
    s = sub.add_parser("synthesize", help="render the job's target motions (analyses first if needed)")
    common(s)
    s.add_argument("--frames", help="target frames to render, e.g. 1-100,120 (overrides the job's frame_range)")
    s.add_argument("--target", action="append", help="only this target (by name); repeatable")
    r = sub.add_parser("run", help="analyze, then synthesize")
    common(r)
    r.add_argument("--frames", help="target frames to render")
    r.add_argument("--target", action="append", help="only this target (by name); repeatable")
    return p


def _progress(quiet):
    if quiet:
        return None
    last = [-1]

    def report(fraction, text=""):
        pct = int(fraction * 100)
        if pct != last[0]:
            last[0] = pct
            print("progress: %3d%% %s" % (pct, text), file=sys.stderr, flush=True)
    return report


class _QuietNativeStderr:
    """Libraries under the native module (libpng, ...) print their own complaints to file descriptor 2
    before an error reaches us; a failed run should end in exactly one line naming the problem. While
    the job runs, descriptor 2 goes to a temporary file and Python's own stderr to the real one; the
    libraries' lines are passed on afterwards only when the run succeeded."""

    def __enter__(self):
        import tempfile
        sys.stderr.flush()
        self.saved = os.dup(2)
        self.captured = tempfile.TemporaryFile()
        os.dup2(self.captured.fileno(), 2)
        self.python_stderr = sys.stderr
        sys.stderr = os.fdopen(os.dup(self.saved), "w", buffering=1)
        return self

    def __exit__(self, exc_type, exc, tb):
        sys.stderr.flush()
        os.dup2(self.saved, 2)
        os.close(self.saved)
        sys.stderr.close()
        sys.stderr = self.python_stderr
        if exc_type is None and not self.failed:
            self.captured.seek(0)
            sys.stderr.write(self.captured.read().decode(errors="replace"))
        self.captured.close()
        return False

    failed = False


def main(argv=None):
    args = _parser().parse_args(argv)
    with _QuietNativeStderr() as quiet:
        code = run_job(args)
        quiet.failed = code != 0
    return code


CANCELLED = "toonsynth: cancelled; frames written so far are complete, re-run to resume"


def error_line(exc):
    """The one line a failed run ends with."""
    text = str(exc).strip()
    return "toonsynth: error: %s" % (text.splitlines()[0] if text else type(exc).__name__)


def run_job(args, prepare=None):
    """Run args.verb (analyze, synthesize, run; or only prepare(job)) on args.job: the exit status and the
    last line on stderr are the same from the shell and from the headless Blender entry. prepare(job),
    when given, runs first (the Blender entry exports the job's BVH motions there)."""
    from . import _native, pipeline
    from .job import JobError, load_job, override

    cancel = _native.CancelFlag()
    # SIGTERM/SIGINT stop between frames and inside native loops; written frames stay complete.
    def stop(signum, frame):
        cancel.set()
    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    verb = args.verb
    try:
        job = load_job(args.job)
        if args.workers is not None:
            override(job, "workers", args.workers, "--workers")
        if prepare is not None:
            prepare(job)
        progress = _progress(getattr(args, "quiet", False))
        if verb in ("analyze", "run"):
            pipeline.analyze(job, force=getattr(args, "force", False),
                             frames=args.frames if verb == "analyze" else None,
                             progress=progress, cancel=cancel)
        if verb in ("synthesize", "run"):
            pipeline.synthesize(job, frames=args.frames, targets=args.target, progress=progress, cancel=cancel)
    except _native.Cancelled:
        print(CANCELLED, file=sys.stderr, flush=True)
        return 130
    except (JobError, pipeline.PipelineError, ValueError, RuntimeError, OSError) as exc:
        print(error_line(exc), file=sys.stderr, flush=True)
        return 1
    except Exception as exc:  # a bug, not bad input: still one line and a failed exit, never a success
        if os.environ.get("TOONSYNTH_DEBUG"):
            raise
        print("toonsynth: error: internal error (%s: %s); TOONSYNTH_DEBUG=1 shows the traceback"
              % (type(exc).__name__, str(exc).strip().splitlines()[0] if str(exc).strip() else ""),
              file=sys.stderr, flush=True)
        return 1
    if cancel.is_set():
        print(CANCELLED, file=sys.stderr, flush=True)
        return 130
    return 0

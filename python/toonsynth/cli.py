"""The `toonsynth` command: analyze a style exemplar once, synthesize target motions from it.

Exit status 0 on success, 1 on bad input or a failed write (one line on stderr naming the file or
setting), 2 on bad usage, 130 when interrupted (SIGINT, SIGTERM). Frames are announced on stdout as
`Saved: '<path>'`. The headless Blender entry (addon/blender/headless.py) is this command line too,
with the job's motions exported through Blender first.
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
    a.add_argument("--motion-stage", action="store_true",
                   help="also run every target's motion stage into the cache (what render-farm chunks reuse)")
    e = sub.add_parser("export-motions", help="turn the job's BVH motions into skeleton files in its cache "
                       "(starts Blender; reused while the inputs are unchanged)")
    common(e)
    z = sub.add_parser("finalize", help="after rendering in chunks: every target's contact sheet and preview "
                       "over its whole range (fails naming frames not rendered yet)")
    common(z)
    z.add_argument("--target", action="append", help="only this target (by name); repeatable")
    _farm_parser(sub)
    for sp in (s, r):
        sp.add_argument("--existing", choices=["changed", "overwrite", "keep"],
                        help="frames already on disk: re-render those made with other settings (the job's "
                             "output.existing, default), re-render all, or keep all")
    return p


def _farm_parser(sub):
    f = sub.add_parser("farm", help="render on a farm: Slurm batch scripts per stage (docs/farm.md)",
                       description="Render a job on a farm manager (docs/farm.md). Flamenco: install the "
                       "job type python/toonsynth/flamenco/toonsynth.js in the Manager instead.")
    engines = f.add_subparsers(dest="engine", required=True)
    s = engines.add_parser(
        "slurm", help="write (and submit) one sbatch script per stage",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Writes one sbatch script per stage into <output folder>/slurm/: export (BVH jobs "
        "only) -> analyze (once, all allotted CPUs; also each target's motion stage) -> one array job per "
        "target, --chunk frames per task (afterok on analyze) -> finalize: contact sheets and previews of "
        "the whole range (afterok on every chunk). Logs go next to the scripts (render-<target>-<task>.log).",
        epilog="Exit status: 0 done; 1 bad job, a failed submission, or (--wait) a failed stage, named "
        "with its log; 2 bad usage.\nExample: toonsynth farm slurm job.json --chunk 8 --wait "
        "--sbatch-args \"--partition=render --cpus-per-task=4\"")
    s.add_argument("job", help="job file (JSON, docs/job-format.md); its cache and outputs must be on a "
                   "file system every node sees")
    s.add_argument("--chunk", type=int, default=10, help="frames per array task (default 10)")
    s.add_argument("--submit", action="store_true", help="submit the scripts with sbatch and print the job ids")
    s.add_argument("--wait", action="store_true", help="submit, then wait: exit 1 naming the failed stage and its "
                   "log when one fails (the stages after it are cancelled; other chunks finish)")
    s.add_argument("--sbatch-args", default="", help="extra sbatch options for every stage, one quoted string, "
                   "e.g. \"--partition=render --cpus-per-task=4\"")
    s.add_argument("--poll", type=float, default=2.0, help=argparse.SUPPRESS)
    s.add_argument("--quiet", action="store_true", help=argparse.SUPPRESS)


def progress_printer(quiet=False):
    """progress(fraction, text) printing a `progress:` line on stderr per whole percent (None when quiet);
    the panel's operators use it too when they run without a UI."""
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


def main(argv=None, prepare=None):
    """The command line; the headless Blender entry calls it too, with prepare (see run_job)."""
    args = _parser().parse_args(argv)
    with _QuietNativeStderr() as quiet:
        code = run_job(args, prepare=prepare)
        quiet.failed = code != 0
    return code


CANCELLED = "toonsynth: cancelled; frames written so far are complete, re-run to resume"


def error_line(exc):
    """The one line a failed run ends with."""
    text = str(exc).strip()
    return "toonsynth: error: %s" % (text.splitlines()[0] if text else type(exc).__name__)


def run_job(args, prepare=None, results=None):
    """Run args.verb (analyze, synthesize, run, finalize, export-motions; farm) on args.job: the exit
    status and the last line on stderr are the same from the shell and from the headless Blender entry.
    prepare(job), when given, runs first (the Blender entry exports the job's BVH motions there).
    results, a dict, receives the analysis folder ("analysis") and the synthesized frames ("written")."""
    results = {} if results is None else results
    if args.verb == "farm":
        return _farm(args)
    from . import _native, job_motions, pipeline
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
        if getattr(args, "existing", None):
            job["output"]["existing"] = args.existing
        if prepare is not None:
            prepare(job)
        progress = progress_printer(getattr(args, "quiet", False))
        if verb == "export-motions":
            if prepare is None and job_motions.needs_blender(job):
                job_motions.export_with_blender(job, job["_path"])
            job_motions.load_motions(job)  # what was written is checked here, not by the first chunk
        if verb in ("analyze", "run"):
            results["analysis"] = pipeline.analyze(job, force=getattr(args, "force", False),
                                                   frames=args.frames if verb == "analyze" else None,
                                                   progress=progress, cancel=cancel)
        if verb == "analyze" and getattr(args, "motion_stage", False):
            pipeline.prepare_targets(job, cancel=cancel)
        if verb == "finalize":
            pipeline.finalize(job, targets=args.target, cancel=cancel)
        if verb in ("synthesize", "run"):
            results["written"] = pipeline.synthesize(job, frames=args.frames, targets=args.target,
                                                     progress=progress, cancel=cancel)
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


def _farm(args):
    from .farm import FarmError, slurm_main
    from .job import JobError
    try:
        return slurm_main(args)
    except (FarmError, JobError, ValueError, OSError) as exc:
        print(error_line(exc), file=sys.stderr, flush=True)
        return 1
    except KeyboardInterrupt:
        print("toonsynth: farm: stopped waiting; the submitted jobs keep running (squeue)", file=sys.stderr)
        return 130

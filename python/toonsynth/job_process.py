"""A job the Blender panel prepared, run in a child process: none of its Python shares Blender's
interpreter (and its global lock) with the interface, so the UI thread never waits for it.

The panel samples the armatures into the job's cache and writes the job file on its own thread; then
run() starts

    <python> -c <bootstrap> <core package> VERB JOB

which is the command line's run_job (cli.py) on that job with the motions read from the cache (no
Blender needed). The child reports on stderr: the command line's `progress:` lines, its one
`toonsynth: error:` line on failure, and on success one `result: <JSON>` line (the analysis folder;
for a synthesis the frames per target, how many were rendered now and the empty frames). run() turns
those into progress calls and the return value, and the cancel flag into SIGTERM: the child stops
between frames and inside native loops and exits 130, leaving only complete frames (every frame is
written under a temporary name and renamed). A child whose parent died stops the same way.
"""
import json
import os
import select
import signal
import subprocess
import sys
import threading
import time

from . import _native, cli, motions

CANCELLED_EXIT = 130
_BOOTSTRAP = ("import importlib, sys; sys.path.insert(0, sys.argv[1]); "
              "sys.exit(importlib.import_module(sys.argv[2] + '.job_process').main(sys.argv[3:]))")


class JobFailed(RuntimeError):
    """The child ended with an error; the message is its one error line (as the command line prints it)."""


def interpreter():
    """The Python the parent runs on: inside Blender sys.executable may be Blender or a launcher shim,
    so the interpreter Blender embeds is found under its installation prefix."""
    candidate = os.path.join(sys.base_prefix, "bin", "python%d.%d" % sys.version_info[:2])
    return candidate if os.access(candidate, os.X_OK) else sys.executable


def _package():
    """(folder to put on sys.path, package name) of this core package, wherever it is installed."""
    here = os.path.dirname(os.path.realpath(__file__))
    return os.path.dirname(here), os.path.basename(here)


def run(verb, job_path, progress=None, cancel=None, on_start=None, poll_s=0.1):
    """Run `verb` ('analyze' or 'synthesize') on the job file in a child process; returns its result
    dict. Raises _native.Cancelled when it was cancelled (cancel.is_set()) and JobFailed on an error.
    on_start(pid) runs once the child exists (the panel lowers its priority there)."""
    folder, package = _package()
    proc = subprocess.Popen([interpreter(), "-c", _BOOTSTRAP, folder, package, verb, job_path],
                            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            cwd=os.path.dirname(os.path.abspath(job_path)))
    try:
        if on_start is not None:
            on_start(proc.pid)
        return _follow(proc, progress, cancel, poll_s)
    finally:
        if proc.poll() is None:  # only when the parent itself failed: never leave the child writing
            proc.kill()
            proc.wait()
        proc.stderr.close()


def _follow(proc, progress, cancel, poll_s):
    fd = proc.stderr.fileno()
    pending, error, result, signalled = b"", None, None, False
    while True:
        if cancel is not None and cancel.is_set() and not signalled:
            proc.send_signal(signal.SIGTERM)
            signalled = True
        if not select.select([fd], [], [], poll_s)[0]:
            continue
        chunk = os.read(fd, 65536)
        if not chunk:
            break
        *lines, pending = (pending + chunk).split(b"\n")
        for raw in lines:
            line = raw.decode(errors="replace")
            if line.startswith("progress:") and progress is not None:
                pct, _, text = line[len("progress:"):].strip().partition("%")
                progress(int(pct) / 100.0, text.strip())
            elif line.startswith("result: "):
                result = json.loads(line[len("result: "):])
            elif line.startswith("toonsynth: error: "):
                error = line[len("toonsynth: error: "):]
            elif line and not line.startswith("progress:") and line != cli.CANCELLED:
                print(line, file=sys.stderr, flush=True)  # the child's other messages, for the console
    code = proc.wait()
    if code == CANCELLED_EXIT or (signalled and code != 0):
        raise _native.Cancelled("cancelled")
    if code != 0 or result is None:
        raise JobFailed(error or "the job's process ended with exit status %d" % code)
    return result


# ---- the child ------------------------------------------------------------------------------------

def synthesis_summary(written, started, cancel=None):
    """What a synthesis reports: {"written": {target: [paths]}, "rendered": frames written since
    `started` (time.time()) (the others were kept: made with these settings), "empty": {target:
    [frames with no painted pixel, frames]} for targets that have such frames}."""
    rendered = sum(1 for paths in written.values() for p in paths
                   if os.path.isfile(p) and os.path.getmtime(p) >= started - 1e-3)
    empty = {}
    for name, paths in written.items():
        n = 0
        for p in paths:
            if cancel is not None and cancel.is_set():
                raise _native.Cancelled("cancelled")
            if os.path.isfile(p) and not (_native.read_image(p)[..., 3] > 0).any():
                n += 1
        if n:
            empty[name] = [n, len(paths)]
    return {"written": written, "rendered": rendered, "empty": empty}


def motions_from_cache(job):
    """The armatures of the panel's job were sampled by the panel into the cache: read them there."""
    for role, m in motions.motion_list(job):
        if m["armature"] and not m["skeleton"]:
            m["skeleton"], m["armature"] = motions.exported_path(job, role), None


def _stop_when_orphaned():
    parent = os.getppid()

    def watch():
        while os.getppid() == parent:
            time.sleep(1.0)
        os.kill(os.getpid(), signal.SIGTERM)  # cli.run_job's handler: stop, keeping complete frames
    threading.Thread(target=watch, daemon=True, name="toonsynth-parent-watch").start()


def main(argv):
    verb, job_path = argv
    args = cli._parser().parse_args([verb, job_path])
    _stop_when_orphaned()
    results, started = {}, time.time()
    code = cli.run_job(args, prepare=motions_from_cache, results=results)
    if code == 0:
        summary = {"analysis": results.get("analysis")}
        if "written" in results:
            summary.update(synthesis_summary(results["written"], started))
        print("result: " + json.dumps(summary), file=sys.stderr, flush=True)
    return code

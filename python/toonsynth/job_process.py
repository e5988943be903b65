"""A job the Blender panel prepared, run in a child process: none of its Python shares Blender's
interpreter (and its global lock) with the interface, so the UI thread never waits for it.

The panel samples the armatures into the job's cache and writes the job file on its own thread; then
run() starts

    <python> -c <bootstrap> <core package> job_process VERB JOB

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

from . import _native, cli, job_motions

CANCELLED_EXIT = 130
# argv: the folder holding the pipeline package, its name (toonsynth),
# the module whose main(argv) runs, its arguments.
_BOOTSTRAP = ("import importlib, sys; sys.path.insert(0, sys.argv[1]); "
              "sys.exit(importlib.import_module(sys.argv[2] + '.' + sys.argv[3]).main(sys.argv[4:]))")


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


def spawn(module, args, cwd=None, stdin=None):
    """Start `python -c <bootstrap> ... <module>.main(args)` of this core package (module: a name in it);
    stdin, bytes, is written to the child's standard input. Its stderr is a pipe for follow()."""
    folder, package = _package()
    # A session of its own: Linux's scheduler (autogroups) then shares the CPU between Blender's session and
    # the job's as wholes, instead of the job's threads taking the share of Blender's interface thread (the
    # panel then gives the job's group the lowest share: on_start).
    proc = subprocess.Popen([interpreter(), "-c", _BOOTSTRAP, folder, package, module] + list(args),
                            stdin=subprocess.DEVNULL if stdin is None else subprocess.PIPE,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, cwd=cwd, start_new_session=True)
    if stdin is not None:
        with proc.stdin:
            proc.stdin.write(stdin)
    return proc


def follow(procs, on_line, cancel=None, poll_s=0.1, on_cancel=None):
    """Wait for the child processes, calling on_line(proc, line) for every line they write on stderr;
    when cancel.is_set(), each is sent SIGTERM (once), after on_cancel(pid) when given. Returns (exit
    statuses, whether they were signalled). A child still running when this is left by an exception is
    killed."""
    pending = {p.stderr.fileno(): [p, b""] for p in procs}
    signalled = False
    try:
        while pending:
            if cancel is not None and cancel.is_set() and not signalled:
                for p in procs:
                    if p.poll() is None:
                        if on_cancel is not None:
                            on_cancel(p.pid)
                        p.send_signal(signal.SIGTERM)
                signalled = True
            for fd in select.select(list(pending), [], [], poll_s)[0]:
                proc, buf = pending[fd]
                chunk = os.read(fd, 65536)
                if not chunk:
                    del pending[fd]
                    lines = [buf] if buf else []
                else:
                    *lines, pending[fd][1] = (buf + chunk).split(b"\n")
                for raw in lines:
                    on_line(proc, raw.decode(errors="replace"))
        return [p.wait() for p in procs], signalled
    finally:
        for p in procs:
            if p.poll() is None:  # only when the parent itself failed: never leave a child writing
                p.kill()
                p.wait()
            p.stderr.close()


def run(verb, job_path, progress=None, cancel=None, on_start=None, poll_s=0.1, on_cancel=None):
    """Run `verb` ('analyze' or 'synthesize') on the job file in a child process; returns its result
    dict. Raises _native.Cancelled when it was cancelled (cancel.is_set()) and JobFailed on an error.
    on_start(pid) runs once the child exists (the panel lowers its priority there), on_cancel(pid) before
    it is told to stop (the panel gives it its priority back, so that it stops quickly on a busy machine)."""
    proc = spawn("job_process", [verb, job_path], cwd=os.path.dirname(os.path.abspath(job_path)))
    if on_start is not None:
        on_start(proc.pid)
    seen = {"error": None, "result": None}

    def on_line(_proc, line):
        if line.startswith("progress:"):
            if progress is not None:
                pct, _, text = line[len("progress:"):].strip().partition("%")
                progress(int(pct) / 100.0, text.strip())
        elif line.startswith("result: "):
            seen["result"] = json.loads(line[len("result: "):])
        elif line.startswith("toonsynth: error: "):
            seen["error"] = line[len("toonsynth: error: "):]
        elif line and line != cli.CANCELLED:
            print(line, file=sys.stderr, flush=True)  # the child's other messages, for the console
    (code,), signalled = follow([proc], on_line, cancel, poll_s, on_cancel)
    return _outcome(code, signalled, seen["error"], seen["result"])


def _outcome(code, signalled, error, result):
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
    for role, m in job_motions.motion_list(job):
        if m["armature"] and not m["skeleton"]:
            m["skeleton"], m["armature"] = job_motions.exported_path(job, role), None


def stop_when_orphaned():
    parent = os.getppid()

    def watch():
        while os.getppid() == parent:
            time.sleep(1.0)
        os.kill(os.getpid(), signal.SIGTERM)  # cli.run_job's handler: stop, keeping complete frames
    threading.Thread(target=watch, daemon=True, name="toonsynth-parent-watch").start()


def main(argv):
    verb, job_path = argv
    args = cli._parser().parse_args([verb, job_path])
    stop_when_orphaned()
    results, started = {}, time.time()
    code = cli.run_job(args, prepare=motions_from_cache, results=results)
    if code == 0:
        summary = {"analysis": results.get("analysis")}
        if "written" in results:
            summary.update(synthesis_summary(results["written"], started))
        print("result: " + json.dumps(summary), file=sys.stderr, flush=True)
    return code

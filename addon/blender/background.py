"""Long work off the UI thread: a worker thread that never touches bpy, polled by a modal operator.

The worker runs a bpy-free callable(progress, cancel) -> result. Analysis and synthesis from the panel
go one step further: the worker only follows a child process running the job (core job_process), so
none of the job's Python holds Blender's interpreter lock while the UI waits for it. `progress(fraction, text)` and the
cancel flag are the only shared state; the modal operator reads the progress on a timer and sets the
flag on Esc. Under --background there is no event loop, so `run_now` runs the same callable
synchronously.

The run state of the session (which job runs, its progress, the last status line and warnings) is
kept here, in module state, never in scene properties: a .blend saved during a run does not reopen
"running", and Ctrl+Z cannot unlock the panel while a job's threads still work. Opening another file
or File > New cancels the running job (load_pre handler) so nothing keeps writing frames unseen.
"""
import os
import threading

# Worker threads run at a low priority and as batch work: the scheduler shares a process' CPU time among
# its threads by priority, so at nice 0 a job's frame workers and their native OpenMP teams (which
# inherit both settings on Linux) took most of Blender's share and the UI thread waited seconds for a
# core. With Linux's per-session scheduling groups (autogroup) this does not slow the job against other
# programs; it only lets Blender's own UI thread go first.
WORKER_NICE = 10


class CancelToken:
    """Shared by the worker and the UI; `native` is handed to long native calls."""

    def __init__(self):
        from .. import _native
        self.native = _native.CancelFlag()

    def set(self):
        self.native.set()

    def is_set(self):
        return self.native.is_set()


class BackgroundJob:
    """`work` runs on its thread from start() (or run(work) when the work is known only later)."""

    def __init__(self, work=None, verb="Work"):
        self.work = work
        self.verb = verb
        self.cancel = CancelToken()
        self.cancel_reason = ""
        self.fraction = 0.0
        self.text = ""
        self.result = None
        self.error = None
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._run, daemon=True, name="toonsynth-" + verb.lower())

    def _progress(self, fraction, text=""):
        with self._lock:
            self.fraction, self.text = float(fraction), text

    def _run(self):
        low_priority()
        try:
            self.result = self.work(self._progress, self.cancel)
        except Exception as exc:  # reported in the UI by the modal operator
            self.error = exc

    def start(self):
        self._thread.start()
        return self

    def run(self, work):
        self.work = work
        return self.start()

    def started(self):
        return self._thread.ident is not None

    def done(self):
        return self.started() and not self._thread.is_alive()

    def snapshot(self):
        with self._lock:
            return self.fraction, self.text

    def join(self, timeout=None):
        if self.started():
            self._thread.join(timeout)


# The job's child processes run in a session of their own (so that Esc stops the whole process group),
# and Linux weighs each session as one scheduling group (autogroup) against Blender's: the idle policy
# inside the job's group alone left Blender's redraws (the UI thread and its software-GL threads) half the
# CPU. So the job's group also gets the lowest share (child_priority): any thread of Blender that wakes
# takes a core from the job at once, and the job has all the CPU the interface leaves. A cancelled job gets
# the normal policy and share back (normal_priority), so it stops within its share of a busy machine.
CHILD_POLICY = getattr(os, "SCHED_IDLE", None)


def low_priority(tid=None, nice=WORKER_NICE):
    """Batch policy and `nice` for a thread (default: the calling one)."""
    tid = threading.get_native_id() if tid is None else tid
    try:  # per-thread on Linux: that thread's own policy and nice value
        os.sched_setscheduler(tid, os.SCHED_BATCH, os.sched_param(0))
        os.setpriority(os.PRIO_PROCESS, tid, nice)
    except (AttributeError, OSError):
        pass


def child_priority(pid):
    """CHILD_POLICY for a child process' main thread (the threads it starts inherit it), and the lowest
    share for its session's scheduling group (Linux autogroup: each session is one group, weighed
    against Blender's as a whole whatever the policy of the threads inside; at the default share, an idle-
    policy job still took half the CPU from Blender's redraws, which ran about twice as long)."""
    try:
        os.sched_setscheduler(pid, CHILD_POLICY, os.sched_param(0))
    except (AttributeError, TypeError, OSError):
        pass
    _autogroup_nice(pid, 19)


def _autogroup_nice(pid, nice):
    """Set the scheduling share of the session `pid` leads (no-op where the kernel has no autogroups)."""
    try:
        with open("/proc/%d/autogroup" % pid, "w") as f:
            f.write("%d" % nice)
    except OSError:
        pass


def normal_priority(pid):
    """Every thread of a child process back at the normal policy and nice 0 (where this process may raise
    priorities): a cancelled job stops within its share of a busy machine's CPU, not a nice-10 share."""
    try:
        tids = [int(t) for t in os.listdir("/proc/%d/task" % pid)]
    except OSError:
        return
    for tid in tids:
        try:
            os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))
            os.setpriority(os.PRIO_PROCESS, tid, 0)
        except (AttributeError, OSError):
            pass
    _autogroup_nice(pid, 0)


def run_now(work, report=None):
    """Synchronous path for blender --background: same callable, progress printed."""
    job = BackgroundJob(work)

    def progress(fraction, text=""):
        if report:
            report(fraction, text)
    job.result = work(progress, job.cancel)
    return job.result


# ---- the session's run state ---------------------------------------------------------------------

class RunState:
    """What the panel shows about the session's work; one job at a time."""

    def __init__(self):
        self.job = None        # the running BackgroundJob, None when idle
        self.status = ""       # last status line (kept after the job ends)
        self.warnings = []     # warnings of the last run's checks, shown in the panel until the next run
        self.fraction = 0.0    # progress of the last job when it ended (1.0: it finished)

    def clear(self):
        self.job, self.status, self.warnings, self.fraction = None, "", [], 0.0


STATE = RunState()


class Busy(RuntimeError):
    """Another ToonSynth job runs in this session."""


def running():
    """The running job, or None."""
    return STATE.job


def reserve(verb):
    """Make a job (not started yet: see BackgroundJob.run) the session's job; Busy when one runs already.
    The panel is locked from here on, also while the main thread still prepares the work."""
    if STATE.job is not None:
        raise Busy("%s is running: wait for it or press Esc to cancel it" % STATE.job.verb)
    STATE.job = BackgroundJob(None, verb)
    STATE.status, STATE.warnings, STATE.fraction = "%s…" % verb, [], 0.0
    return STATE.job


def start(verb, work):
    """Start `work` on a worker thread as the session's job; Busy when one runs already."""
    return reserve(verb).run(work)


def finish(job):
    """The modal operator hands its job back when it has ended; True when it was still the current one."""
    if STATE.job is job:
        STATE.job = None
        if job.started():
            STATE.fraction = job.snapshot()[0]
        return True
    return False


def cancel(reason="", wait=None):
    """Ask the running job to stop (it ends after the frames in progress); `wait` seconds for it.
    Returns the job, or None when none ran."""
    job = STATE.job
    if job is None:
        return None
    job.cancel_reason = reason
    job.cancel.set()
    if wait:
        job.join(wait)
    return job


# Opening another file must not leave a job writing frames with nothing on screen to show or stop it:
# the job is cancelled before the file is read, waited for (a frame in progress stops inside the native
# loops, well under this), and the run state starts empty for the new file.
LOAD_CANCEL_WAIT_S = 10.0


def _on_load_pre(*_args):
    job = cancel("another file was opened", wait=LOAD_CANCEL_WAIT_S)
    STATE.clear()  # the warnings and status belonged to the file being closed
    if job is not None:
        STATE.status = "%s cancelled: another file was opened" % job.verb
        print("toonsynth: %s (the frames written so far are complete)" % STATE.status)


def _persistent(fn):
    from bpy.app.handlers import persistent
    return persistent(fn)


_handlers = []


def register():
    import bpy
    fn = _persistent(_on_load_pre)
    bpy.app.handlers.load_pre.append(fn)
    _handlers.append((bpy.app.handlers.load_pre, fn))


def unregister():
    cancel("the add-on was disabled", wait=LOAD_CANCEL_WAIT_S)
    STATE.clear()
    while _handlers:
        hook, fn = _handlers.pop()
        if fn in hook:
            hook.remove(fn)

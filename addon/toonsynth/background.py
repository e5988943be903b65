"""Long work off the UI thread: a worker thread that never touches bpy, polled by a modal operator.

The worker runs a bpy-free callable(progress, cancel) -> result. `progress(fraction, text)` and the
cancel flag are the only shared state; the modal operator copies progress into scene properties on a
timer and sets the flag on Esc. Under --background there is no event loop, so `run_now` runs the same
callable synchronously.
"""
import threading


class CancelToken:
    """Shared by the worker and the UI; `native` is handed to long native calls."""

    def __init__(self):
        from .core import _native
        self.native = _native.CancelFlag()

    def set(self):
        self.native.set()

    def is_set(self):
        return self.native.is_set()


class BackgroundJob:
    def __init__(self, work):
        self.work = work
        self.cancel = CancelToken()
        self.fraction = 0.0
        self.text = ""
        self.result = None
        self.error = None
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _progress(self, fraction, text=""):
        with self._lock:
            self.fraction, self.text = float(fraction), text

    def _run(self):
        try:
            self.result = self.work(self._progress, self.cancel)
        except Exception as exc:  # reported in the UI by the modal operator
            self.error = exc

    def start(self):
        self._thread.start()
        return self

    def done(self):
        return not self._thread.is_alive()

    def snapshot(self):
        with self._lock:
            return self.fraction, self.text

    def join(self, timeout=None):
        self._thread.join(timeout)


def run_now(work, report=None):
    """Synchronous path for blender --background: same callable, progress printed."""
    job = BackgroundJob(work)

    def progress(fraction, text=""):
        if report:
            report(fraction, text)
    job.result = work(progress, job.cancel)
    return job.result

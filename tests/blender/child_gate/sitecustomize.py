"""Put on PYTHONPATH by ui_screenshot.py for the job's child process (core job_process): with
TOONSYNTH_TEST_HOLD_UNTIL set, every synthesis frame after the first waits until this process has received
its SIGTERM (the Esc the UI script presses), as frame_gate does inside Blender. Released on the signal itself,
not on the UI seeing Esc: the held frames then meet the run's cancel flag already set, however soon after
Esc the panel's worker sends the signal."""
import os
import signal
import sys
import threading

if os.environ.get("TOONSYNTH_TEST_HOLD_UNTIL"):
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    from frame_gate import hold_frames_after_the_first
    from toonsynth import transfer

    _terminated = threading.Event()
    _install = signal.signal

    def _watching(signum, handler):
        """signal.signal that also marks SIGTERM's arrival, after the command line's own handler ran."""
        if signum == signal.SIGTERM and callable(handler):
            def on_term(s, f, handler=handler):
                try:
                    return handler(s, f)
                finally:
                    _terminated.set()
            return _install(signum, on_term)
        return _install(signum, handler)
    signal.signal = _watching
    hold_frames_after_the_first(transfer.TargetRenderer, _terminated.is_set)

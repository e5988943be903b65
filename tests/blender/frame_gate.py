"""Holds a synthesis run after its first frame so a cancel lands mid-run however loaded the machine is
(the 128 px test frames render in milliseconds): used by test_ui_operators and ui_screenshot.py."""
import threading
import time

HANG_GUARD_S = 900  # only so that a broken cancel fails instead of hanging the suite; not a timing bar


def hold_frames_after_the_first(renderer_class, release):
    """Patch renderer_class's two per-frame syntheses (transfer.TargetRenderer's synthesize and
    synthesize_rectified, the default path) so that the first frame to start synthesizes at once and every
    other frame waits until release() is true, then goes on into the native synthesis (which raises
    Cancelled when the run's cancel flag is set). Returns a function that undoes the patch."""
    names = ("synthesize", "synthesize_rectified")
    originals = {name: getattr(renderer_class, name) for name in names}
    first = threading.Lock()

    def held(original):
        def synthesize(self, *args, **kwargs):
            if not first.acquire(blocking=False):
                for _ in range(int(HANG_GUARD_S / 0.01)):
                    if release():
                        break
                    time.sleep(0.01)
            return original(self, *args, **kwargs)
        return synthesize
    for name in names:
        setattr(renderer_class, name, held(originals[name]))
    return lambda: [setattr(renderer_class, name, f) for name, f in originals.items()]


def wait_until(condition):
    """Poll condition() every 10 ms until it is true (True) or the hang guard runs out (False)."""
    for _ in range(int(HANG_GUARD_S / 0.01)):
        if condition():
            return True
        time.sleep(0.01)
    return False

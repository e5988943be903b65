"""Put on PYTHONPATH by ui_screenshot.py for the job's child process (core job_process): with
TOONSYNTH_TEST_HOLD_UNTIL=FILE set, every synthesis frame after the first waits until FILE exists (the
UI script creates it once the modal operator has taken Esc), as frame_gate does inside Blender."""
import os
import sys

_flag = os.environ.get("TOONSYNTH_TEST_HOLD_UNTIL")
if _flag:
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    from frame_gate import hold_frames_after_the_first
    from toonsynth import transfer
    hold_frames_after_the_first(transfer.TargetRenderer, lambda: os.path.exists(_flag))

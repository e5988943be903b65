"""The built-in demo data: a layered watercolor character, a source walk, hand-colored exemplar
frames with motion and appearance stylization, and target motions (a sneak and a run).

bpy-free; numpy and OpenCV only. Entry points: `write_demo(out_dir, ...)` and
`python3 -m toonsynth.demo OUT_DIR`. Format: docs/demo.md.
"""
from .generate import build_puppet, write_demo
from .posing import render_skeleton_only

__all__ = ["build_puppet", "render_skeleton_only", "write_demo"]

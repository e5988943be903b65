"""Runs pytest inside Blender: blender -b --factory-startup --python-exit-code 1 --python run_pytest.py -- ARGS"""
import os
import sys

import pytest

args = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else [os.path.dirname(__file__)]
code = pytest.main(args)
if code != 0:
    raise SystemExit(code)  # with --python-exit-code 1 Blender then exits non-zero

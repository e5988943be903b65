"""Command line: python3 -m toonsynth {analyze,synthesize,run} JOB [options]   (see docs/user-guide.md)"""
import sys

from .cli import main

sys.exit(main())

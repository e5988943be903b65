import os
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, os.path.join(ROOT, "python"))
SHARED_DATA = os.path.join(os.path.dirname(ROOT), "shared", "data")

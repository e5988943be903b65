"""The README's "How it works" table names every module of the product: each Python module, each add-on
module and each native stage header (a new or renamed module without its row fails here)."""
import glob
import os
import re

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def _table_paths():
    with open(os.path.join(ROOT, "README.md"), encoding="utf-8") as f:
        text = f.read()
    section = text.split("## How it works", 1)[1].split("\n## ", 1)[0]
    paths = set()
    for span in re.findall(r"`([^`]+)`", section):
        m = re.fullmatch(r"([^{}]*)\{([^{}]*)\}([^{}]*)", span)
        names = [m.group(1) + n + m.group(3) for n in m.group(2).split(",")] if m else [span]
        paths.update(n.replace("native/…/", "native/include/toonsynth/") for n in names)
    return paths


def _modules():
    found = []
    for pattern in ("python/toonsynth/*.py", "python/toonsynth/*/*.py", "python/toonsynth/flamenco/*.js",
                    "addon/*/*.py", "native/include/toonsynth/*.hpp", "native/tools/*.cpp"):
        found += [os.path.relpath(p, ROOT) for p in glob.glob(os.path.join(ROOT, pattern))]
    return sorted(p for p in found if os.path.basename(p) not in ("__init__.py", "__main__.py"))


def test_the_readme_table_lists_every_module():
    listed = _table_paths()
    assert [m for m in _modules() if m not in listed] == []


def test_every_module_the_table_names_exists():
    assert sorted(p for p in _table_paths() if "/" in p and not os.path.exists(os.path.join(ROOT, p))) == []

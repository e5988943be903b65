"""Frame ranges, output file names and the resume rule shared by every writer of frames."""
import hashlib
import os
import re
import socket
import uuid


class FrameRangeError(ValueError):
    pass


def parse_frame_range(text, available=None):
    """'1-100,120,130-140' -> sorted unique list of ints. `available` (a range/list) bounds it."""
    if text is None or text.strip() == "":
        if available is None:
            raise FrameRangeError("empty frame range")
        return list(available)
    frames = set()
    for part in text.split(","):
        part = part.strip()
        m = re.fullmatch(r"(-?\d+)(?:\s*-\s*(-?\d+))?", part)
        if not m:
            raise FrameRangeError("bad frame range item %r in %r (use e.g. 1-100,120)" % (part, text))
        a = int(m.group(1))
        b = int(m.group(2)) if m.group(2) is not None else a
        if b < a:
            raise FrameRangeError("frame range %r runs backwards" % part)
        frames.update(range(a, b + 1))
    frames = sorted(frames)
    if available is not None:
        avail = set(available)
        outside = [f for f in frames if f not in avail]
        if outside:
            lo, hi = min(available), max(available)
            raise FrameRangeError("frames %s are outside the motion's frames %d-%d" % (
                _compact(outside), lo, hi))
    return frames


def _compact(frames):
    frames = sorted(frames)
    out, start = [], frames[0]
    for a, b in zip(frames, frames[1:] + [None]):
        if b != a + 1:
            out.append(str(start) if start == a else "%d-%d" % (start, a))
            start = b
    return ",".join(out)


def frame_path(pattern, frame, **fields):
    """Fill '{target}' style fields and the run of '#' with the zero-padded frame number."""
    path = pattern.format(**fields) if fields else pattern
    m = re.search(r"#+", path)
    if not m:
        raise ValueError("output pattern %r has no #### frame number" % pattern)
    return path[:m.start()] + "%0*d" % (len(m.group(0)), frame) + path[m.end():]


# What to do with a frame already on disk (output.existing): re-render it when it was rendered with
# other settings (its key differs), always re-render it, or always keep it.
EXISTING_FRAMES = ("changed", "overwrite", "keep")


def frame_key_path(path, keys_dir):
    """Where the fingerprint of the settings a frame was rendered with is kept: in `keys_dir` (the job's
    cache, so the output folder holds only images), one small file per frame (frames rendered on
    different machines never share a file), under a tag of the frame's folder."""
    folder, name = os.path.split(os.path.abspath(path))
    return os.path.join(keys_dir, hashlib.sha256(folder.encode()).hexdigest()[:16], name + ".key")


def read_frame_key(path, keys_dir):
    try:
        with open(frame_key_path(path, keys_dir), encoding="ascii") as f:
            return f.read().strip()
    except (OSError, UnicodeDecodeError):
        return None


def write_frame_key(path, key, keys_dir):
    """Written after the frame itself (temporary name, renamed): a frame without its key is re-rendered."""
    kp = frame_key_path(path, keys_dir)
    os.makedirs(os.path.dirname(kp), exist_ok=True)
    tmp = temporary_name(kp)
    with open(tmp, "w", encoding="ascii") as f:
        f.write(key)
    os.replace(tmp, kp)


def frames_to_do(pattern, frames, key_of=None, existing="changed", keys_dir=None, **fields):
    """The frames to render: those whose final file does not exist yet or does not decode (files this
    project writes are verified, then renamed into place; one that does not decode was left by
    something else, e.g. a copy that broke off), so an interrupted run resumes where it stopped; with `key_of(frame)`
    (keys in `keys_dir`) and existing='changed' also those rendered with other settings;
    existing='overwrite': all."""
    if existing not in EXISTING_FRAMES:
        raise ValueError("existing: must be one of %s, got %r" % (", ".join(EXISTING_FRAMES), existing))
    if existing == "overwrite":
        return list(frames)
    todo = []
    for f in frames:
        path = frame_path(pattern, f, **fields)
        if not frame_is_complete(path):
            todo.append(f)
        elif existing == "changed" and key_of is not None and read_frame_key(path, keys_dir) != key_of(f):
            todo.append(f)
    return todo


def temporary_name(path, ext=""):
    """A temporary name beside `path` that no other writer uses at the same time (host and process in
    it, as render-farm chunks on a shared folder may write one file at once); `ext` keeps an extension
    a writer needs (ffmpeg, numpy)."""
    return "%s.tmp%s-%d-%s%s" % (path, _host(), os.getpid(), uuid.uuid4().hex[:8], ext)


def _host():
    """This host's short name as it stands in temporary names ('-' would be read as the separator)."""
    return socket.gethostname().split(".")[0].replace("-", "_") or "host"


_TEMP = re.compile(r"\.tmp(?:(?P<host>[^-./]+)-)?(?P<pid>\d+)")


def abandoned_temporary(name):
    """Whether a temporary file (`.tmp<host>-<pid>-<random>`, the Python and the native writers alike)
    was left by a writer that is gone: one of this host whose process no longer runs. Another host's,
    or a live one's, is kept."""
    m = _TEMP.search(os.path.basename(name))
    if not m:
        return True
    if m.group("host") and m.group("host") != _host():
        return False
    try:
        os.kill(int(m.group("pid")), 0)
    except ProcessLookupError:
        return True
    except (PermissionError, OverflowError):
        return False
    return False


def frame_is_complete(path):
    """True when the image at path exists and decodes whole."""
    if not os.path.exists(path):
        return False
    from . import _native
    try:
        _native.read_image(path)
    except (RuntimeError, ValueError):
        return False
    return True

"""Frame ranges, output file names and the resume rule shared by every writer of frames."""
import os
import re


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


def frames_to_do(pattern, frames, **fields):
    """The frames whose final file does not exist yet or does not decode, so an interrupted run resumes
    where it stopped. Files this project writes are complete (verified, then renamed into place); a
    file that does not decode was left by something else (an older build on a full disk, a copy
    that broke off) and is rendered again."""
    return [f for f in frames if not frame_is_complete(frame_path(pattern, f, **fields))]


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

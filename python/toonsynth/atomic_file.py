"""Writes that cannot lie: every file goes to a unique temporary name beside its final one, is flushed
to the disk (a full disk or an I/O error shows here, not after the rename), optionally checked by
reading it back, and only then renamed into place. On any failure the temporary is removed and a
WriteError names the final file: a reader never finds a half-written file under a final name.
"""
import os

from .frame_files import temporary_name


class WriteError(OSError):
    """A file could not be written completely; the message names it."""


def write_atomic(path, write, verify=None):
    """write(tmp) fills a temporary file; verify(tmp) (optional) raises when it does not read back."""
    path = os.fspath(path)
    # Host, process and a random part in the name (render-farm chunks may write one file at once; a
    # gone writer's temporary is recognised by it), the final extension last: writers that pick the
    # format by name see the right one.
    tmp = temporary_name(path, os.path.splitext(path)[1])
    try:
        write(tmp)
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        if os.path.getsize(tmp) == 0:
            raise WriteError("%s: cannot write (nothing was written)" % path)
        if verify is not None:
            verify(tmp)
        os.replace(tmp, path)
    except BaseException as exc:
        try:
            os.remove(tmp)
        except OSError:
            pass
        if isinstance(exc, OSError) and not isinstance(exc, WriteError):
            raise WriteError("%s: cannot write (%s)" % (path, exc.strerror or exc)) from None
        raise
    return path

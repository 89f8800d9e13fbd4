"""Writing a file atomically, as every file of the project is written: into a temporary file
next to it, then renamed into place, so that a reader sees the old file or the whole new
one, and a failure leaves nothing behind."""
import os
import tempfile


def write_atomically(path, suffix, write):
    """Calls write(f) with `f` a binary file open on a temporary file next to `path`
    (named .tmp-*`suffix`), syncs it, and renames it to `path` with the mode a new file gets
    (0666 less the umask). On any failure the temporary file is removed and `path` is left
    as it was."""
    fd, tmp = tempfile.mkstemp(prefix=".tmp-", suffix=suffix, dir=os.path.dirname(os.path.abspath(path)))
    try:
        with os.fdopen(fd, "w+b") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise

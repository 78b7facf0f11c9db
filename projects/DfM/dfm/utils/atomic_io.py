"""Atomic file writes: a temporary file beside the target, then a rename.

An interrupted run (an exception, Ctrl-C) then never leaves a truncated
file under the final name that a later run would read as valid: the target
is either absent, its previous version, or complete.
"""
import os
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator, Union

PathLike = Union[str, Path]

#: Marker in the names of the temporary files (``.<name>.<random>.tmp<ext>``).
TMP_MARKER = '.tmp'


@contextmanager
def atomic_write(path: PathLike) -> Iterator[Path]:
    """Yield a temporary path to write; rename it to ``path`` on success.

    The temporary file lies in ``path``'s directory (so ``os.replace`` is a
    rename on the same file system) and keeps its extension (so writers
    that pick the format from the name, e.g. ``cv2.imwrite`` or
    ``mmengine.dump``, write the right one). If the block raises, the
    temporary file is removed and ``path`` is left as it was. The final
    file gets the permissions of a newly created file (``0o666`` less the
    umask), not the temporary file's private ``0o600``.

    Args:
        path (str | Path): The final file.

    Yields:
        Path: The temporary file to write (it exists, empty).
    """
    path = Path(path)
    fd, tmp_name = tempfile.mkstemp(
        dir=path.parent,
        prefix=f'.{path.name}.',
        suffix=f'{TMP_MARKER}{path.suffix}')
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        yield tmp
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def _umask() -> int:
    """The process's umask (read by setting it and restoring it)."""
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def atomic_write_text(path: PathLike, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically.

    Args:
        path (str | Path): The final file.
        text (str): Its content.
    """
    with atomic_write(path) as tmp:
        tmp.write_text(text, encoding='utf-8')

"""Reading the project's text inputs (calibration, labels, poses, splits)."""
from pathlib import Path


def read_utf8_text(path: Path, expected: str) -> str:
    """The UTF-8 text of ``path``; a binary or otherwise non-UTF-8 file
    raises a ``ValueError`` naming it, the first bad byte and its offset,
    and what was expected (instead of a bare codec error).

    Args:
        path (Path): The file.
        expected (str): What the file should hold, for the message (e.g.
            ``'a KITTI calibration file'``).

    Returns:
        str: The text.
    """
    try:
        return path.read_text(encoding='utf-8')
    except UnicodeDecodeError as err:
        raise ValueError(f'{path}: not a UTF-8 text file (byte '
                         f'0x{err.object[err.start]:02x} at offset '
                         f'{err.start}); expected {expected} in text '
                         'form') from None

"""Atomic writes: the final file appears whole, with the permissions of a
newly created file; a failed write leaves nothing behind."""
import os
import stat

import pytest

from dfm.utils.atomic_io import TMP_MARKER, atomic_write, atomic_write_text


def test_final_file_has_umask_permissions(tmp_path):
    """mkstemp creates the temporary file 0o600; the written file must be
    readable as any new file would be (0o666 less the umask), e.g. a
    converted checkpoint shared with other users."""
    old = os.umask(0o022)
    try:
        target = tmp_path / 'out.txt'
        atomic_write_text(target, 'data')
        assert target.read_text() == 'data'
        assert stat.S_IMODE(target.stat().st_mode) == 0o644
        os.umask(0o077)
        private = tmp_path / 'private.txt'
        atomic_write_text(private, 'data')
        assert stat.S_IMODE(private.stat().st_mode) == 0o600
    finally:
        os.umask(old)


def test_failed_write_leaves_the_target_and_no_temporary(tmp_path):
    target = tmp_path / 'out.txt'
    target.write_text('old')
    with pytest.raises(RuntimeError):
        with atomic_write(target) as tmp:
            tmp.write_text('new')
            raise RuntimeError('interrupted')
    assert target.read_text() == 'old'
    assert not [p for p in tmp_path.iterdir() if TMP_MARKER in p.name]

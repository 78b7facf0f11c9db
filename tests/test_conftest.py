"""The suite's own machinery in tests/conftest.py: the summary line of the
tests skipped without the real KITTI sample."""
import shutil
import subprocess
import sys
from pathlib import Path

CONFTEST = Path(__file__).resolve().parent / 'conftest.py'


def test_real_data_skips_are_summarized(tmp_path):
    """A pytest run with the suite's conftest where ``../shared/data`` is
    absent: the two tests that need the real sample skip, the other
    passes, and the run ends with one line counting the two and naming the
    reason.

    Catches (verified) the summary hook removed, and every skip counted as
    a real-data one (3 instead of 2)."""
    suite = tmp_path / 'repo' / 'tests'
    suite.mkdir(parents=True)
    shutil.copy(CONFTEST, suite / 'conftest.py')
    (suite / 'test_sample.py').write_text(
        'import pytest\n\n\n'
        'def test_a(shared_sample_dir):\n    pass\n\n\n'
        'def test_b(real_kitti_pair):\n    pass\n\n\n'
        'def test_c():\n    pytest.skip("another reason")\n\n\n'
        'def test_d():\n    pass\n')
    proc = subprocess.run([
        sys.executable, '-m', 'pytest', '-q', '-p', 'no:cacheprovider',
        str(suite)
    ],
                          cwd=tmp_path / 'repo',
                          capture_output=True,
                          text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    shared = tmp_path / 'shared' / 'data' / 'kitti_temporal_sample'
    lines = proc.stdout.splitlines()
    summary = [line for line in lines if 'real-data tests skipped' in line]
    assert summary == [
        f'2 real-data tests skipped: real KITTI sample not found at {shared} '
        '(expected ../shared/data beside the repository)'
    ], proc.stdout
    assert '1 passed, 3 skipped' in proc.stdout

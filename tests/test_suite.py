"""The test suite's own set-up (tests/conftest.py): plain pytest is refused at once."""
import os
import pathlib
import subprocess
import sys

from conftest import REFUSAL

ROOT = pathlib.Path(__file__).resolve().parents[1]


def test_plain_pytest_outside_the_environment_is_refused_with_one_line():
    """Without the environment of scripts/run_tests.py, importing a script would re-execute
    pytest with its output lost (a silent exit 0 without a test run): conftest.py stops
    first, with exit status 4 (a usage error) and one line that names the right command."""
    clean = {k: v for k, v in os.environ.items() if k in ('PATH', 'HOME', 'LANG', 'TMPDIR')}
    result = subprocess.run([sys.executable, '-m', 'pytest', 'tests', '-q'], cwd=ROOT,
                            env=clean, capture_output=True, text=True, timeout=120)
    assert result.returncode == 4, result.stdout[-2000:] + result.stderr[-2000:]
    assert result.stderr.strip().splitlines() == [f'ERROR: {REFUSAL}']
    assert 'python scripts/run_tests.py' in REFUSAL and result.stdout.strip() == ''

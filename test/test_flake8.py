"""flake8 with the ament configuration, as every ament_python package runs it."""
from pathlib import Path

from ament_flake8.main import main_with_errors
import pytest

REPO = Path(__file__).resolve().parents[1]

# ament_flake8 lints the working directory and already skips folders whose names start
# with '.' or '_' (.venv/, .git/, __pycache__/); these are colcon's and `make demo`'s output.
EXCLUDE = ['--exclude', 'build', 'install', 'log', 'results']


@pytest.mark.flake8
@pytest.mark.linter
def test_flake8(monkeypatch):
    monkeypatch.chdir(REPO)
    rc, errors = main_with_errors(argv=EXCLUDE)
    assert rc == 0, \
        'Found %d code style errors / warnings:\n' % len(errors) + \
        '\n'.join(errors)

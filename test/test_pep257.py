"""pydocstyle with the ament convention, as every ament_python package runs it."""
from pathlib import Path

from ament_pep257.main import main
import pytest

REPO = Path(__file__).resolve().parents[1]

# Folders starting with '.' or '_' (.venv/, __pycache__/) are skipped by ament_pep257
# itself; these are colcon's and `make demo`'s output.
EXCLUDE = ['--exclude', 'build', 'install', 'log', 'results']


@pytest.mark.linter
@pytest.mark.pep257
def test_pep257(monkeypatch):
    monkeypatch.chdir(REPO)
    rc = main(argv=['.', 'test', *EXCLUDE])
    assert rc == 0, 'Found code style errors / warnings'

"""The repository's Python sources that the ament linters check."""

from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parent.parent

# Named explicitly rather than '.', so that the venv and colcon's build/, install/ and log/
# in the repository root are never linted.
_LINTED = ('ebac_ros', 'test', 'launch', 'benchmarks')


def lint_paths():
    """Return the linted paths that exist, relative to the repository root."""
    paths = [name for name in _LINTED if (REPO_ROOT / name).exists()]
    paths += sorted(path.name for path in REPO_ROOT.glob('*.py'))
    return paths

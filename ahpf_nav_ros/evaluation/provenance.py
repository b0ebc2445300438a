"""Where a result comes from: package versions and the source tree's git commit."""

import os
import platform
import subprocess
from importlib import metadata

#: Packages whose versions go into the report.
VERSION_PACKAGES = ('numpy', 'scipy', 'osqp', 'shapely', 'ompl', 'scikit-fmm', 'numba',
                    'elkai', 'matplotlib')


def package_versions():
    """Versions of the packages the numbers depend on, plus Python's."""
    out = {'python': platform.python_version()}
    for name in VERSION_PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


def _git(args, cwd):
    try:
        res = subprocess.run(['git'] + args, cwd=cwd, capture_output=True, text=True,
                             timeout=10, check=False)
    except (OSError, subprocess.SubprocessError):
        return None
    return res.stdout.strip() if res.returncode == 0 else None


def git_description(path=None):
    """Commit of the source tree (``git describe --always``), ``-dirty`` if changed, or None.

    Changes under ``docs/`` do not count: ``scripts/make_results.sh`` regenerates the
    report and figures there while it runs, which would mark every report dirty.

    Parameters
    ----------
    path : str, optional
        A directory inside the checkout (default: this package's).
    """
    here = path or os.path.dirname(os.path.abspath(__file__))
    root = _git(['rev-parse', '--show-toplevel'], here)
    commit = _git(['describe', '--always'], here) if root else None
    if not commit:
        return None
    changed = _git(['status', '--porcelain', '--untracked-files=no', '--', '.',
                    ':(exclude)docs'], root)
    return commit + '-dirty' if changed else commit

"""Numerical core of ahpf_nav_ros: plain numpy / scipy / osqp / shapely, no ROS imports.

The public API is importable from here::

    from ahpf_nav_ros.core import PolicySet, Workspace

The names are resolved on first use, so importing one submodule (as the nodes do) does
not pay for the others.
"""

import importlib

#: Public name -> submodule that defines it.
_EXPORTS = {
    'Workspace': 'workspace', 'Waypoint': 'workspace', 'PolicySet': 'policy_set',
    'TrainingConfig': 'config', 'WorkspaceError': 'errors', 'PolicyError': 'errors',
    'FatasPolicy': 'policy', 'train_workspace': 'pipeline',
}

__all__ = sorted(_EXPORTS)


def __getattr__(name):
    if name not in _EXPORTS:
        raise AttributeError(f'module {__name__!r} has no attribute {name!r}')
    value = getattr(importlib.import_module(f'{__name__}.{_EXPORTS[name]}'), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(__all__))

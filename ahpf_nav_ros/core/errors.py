"""Exceptions raised by the core, each naming what was wrong and why."""


class WorkspaceError(ValueError):
    """A workspace file or map is malformed.

    The message starts with the offending key (e.g. ``obstacles[1]``) and says why.
    """

    def __init__(self, key, reason):
        self.key = key
        self.reason = reason
        super().__init__(f'{key}: {reason}')


class PolicyError(ValueError):
    """A policy directory is missing, corrupt, or does not match its manifest."""

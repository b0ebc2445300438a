"""A trained policy directory: ``manifest.json`` plus ``waypoint_<id>-<sha>.npz`` files.

Every file is written atomically (temporary file in the same directory, then
``os.replace``), the npz files first and the manifest last, and policy files are named
by their content, so an interrupted write leaves the previous directory intact. The
manifest records each npz file's sha256; :meth:`PolicySet.load` refuses a file whose
hash differs, a manifest whose workspace does not hash to what it says, or arrays that
do not fit together.
"""

import hashlib
import io
import json
import os
import tempfile

import numpy as np

from ahpf_nav_ros.core.costs import matrix_from_json
from ahpf_nav_ros.core.errors import PolicyError, WorkspaceError
from ahpf_nav_ros.core.policy import FatasPolicy
from ahpf_nav_ros.core.workspace import LEGACY_CORNERS, Workspace, as_points

#: Written by this version. 2 adds failed waypoints (``status: failed``) and the speed law;
#: 3 adds circulation terms (``vortex_centres`` in the policy files, their weights after
#: the sources' in ``W``); version 1-2 directories still load (no vortices).
SCHEMA_VERSION = 3
SUPPORTED_SCHEMA_VERSIONS = (1, 2, 3)
MANIFEST = 'manifest.json'
#: ``status`` of a manifest waypoint entry whose training found no safe policy.
FAILED = 'failed'


def waypoint_file(wid, initial=False, digest=None):
    """File name of a waypoint's final (or initial) policy.

    With ``digest`` (the file's sha256) the name carries its first 12 hex digits, so a
    new version never overwrites the file a current manifest names.
    """
    tag = f'-{digest[:12]}' if digest else ''
    return f'waypoint_{wid}_initial{tag}.npz' if initial else f'waypoint_{wid}{tag}.npz'


def atomic_write(path, data):
    """Write bytes to ``path`` atomically (same-directory temp file + rename)."""
    directory = os.path.dirname(os.path.abspath(path))
    fd, tmp = tempfile.mkstemp(prefix='.tmp-', dir=directory)
    try:
        # mkstemp creates 0600; policy files are meant to be read by other users' nodes.
        os.fchmod(fd, 0o644)
        with os.fdopen(fd, 'wb') as stream:
            stream.write(data)
            stream.flush()
            os.fsync(stream.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def policy_bytes(policy):
    """The npz serialisation of a policy (numeric arrays only)."""
    buffer = io.BytesIO()
    np.savez(buffer, **policy.to_arrays())
    return buffer.getvalue()


def sha256_file(path):
    """sha256 (hex) of a file's bytes."""
    with open(path, 'rb') as stream:
        return hashlib.sha256(stream.read()).hexdigest()


def json_digest(value):
    """sha256 (hex) of the canonical JSON of ``value`` (sorted keys, no spaces)."""
    text = json.dumps(value, sort_keys=True, separators=(',', ':'))
    return hashlib.sha256(text.encode()).hexdigest()


def write_json(path, value):
    """Write ``value`` as JSON to ``path`` atomically (strict JSON: no NaN)."""
    text = json.dumps(value, indent=1, sort_keys=True, allow_nan=False)
    atomic_write(path, text.encode())


def write_manifest(directory, manifest):
    """Write ``manifest.json`` atomically."""
    write_json(os.path.join(directory, MANIFEST), manifest)


def read_manifest(directory):
    """Parse ``manifest.json``; PolicyError if missing or malformed."""
    path = os.path.join(os.fspath(directory), MANIFEST)
    if not os.path.isdir(os.fspath(directory)):
        raise PolicyError(f'policy directory {directory} does not exist')
    try:
        with open(path, encoding='utf-8') as stream:
            manifest = json.load(stream)
    except FileNotFoundError:
        raise PolicyError(f'{path} is missing: not a policy directory '
                          '(run train_policies first)') from None
    except (OSError, ValueError) as exc:
        raise PolicyError(f'{path} is unreadable or not valid JSON: {exc}') from None
    if not isinstance(manifest, dict):
        raise PolicyError(f'{path}: the manifest must be a JSON object')
    version = manifest.get('schema_version')
    if isinstance(version, bool) or version not in SUPPORTED_SCHEMA_VERSIONS:
        raise PolicyError(f'{path}: schema_version {version!r} is not supported '
                          f'(supported: {", ".join(map(str, SUPPORTED_SCHEMA_VERSIONS))})')
    return manifest


def load_policy_file(path, sha256):
    """Load one waypoint npz after checking it exists and matches its manifest sha256.

    Raises
    ------
    PolicyError
        Missing, modified or unreadable file.
    """
    if not os.path.isfile(path):
        raise PolicyError(f'{path} is missing')
    if sha256_file(path) != sha256:
        raise PolicyError(f'{path} does not match the sha256 in the manifest '
                          '(corrupt or modified)')
    try:
        with np.load(path, allow_pickle=False) as arrays:
            return FatasPolicy.from_arrays({k: arrays[k] for k in arrays.files})
    except (OSError, ValueError, KeyError) as exc:
        raise PolicyError(f'{path} is not a valid policy file: {exc}') from None


class PolicySet:
    """The trained policies of one workspace.

    Parameters
    ----------
    workspace : Workspace
    policies : dict of int -> FatasPolicy
        Trained waypoints only.
    manifest : dict, optional
    failed : dict of int -> str, optional
        Waypoints whose training found no safe policy, with the one-line reason.
    """

    def __init__(self, workspace, policies, manifest=None, failed=None):
        self.workspace = workspace
        self.policies = dict(policies)
        self.manifest = manifest or {}
        self.failed = dict(failed or {})
        self._cache_goal = None
        self._cache = None

    @property
    def waypoint_ids(self):
        """Ids of the trained (usable) waypoints, in workspace order."""
        return [wid for wid in self.workspace.waypoint_ids if wid in self.policies]

    def available(self, wid):
        """Whether waypoint ``wid`` has a trained policy."""
        return wid in self.policies

    def unavailable_reason(self, wid):
        """Why waypoint ``wid`` cannot be driven to, or None if it can."""
        if wid in self.policies:
            return None
        if wid in self.failed:
            return f'waypoint {wid} failed training: {self.failed[wid]}'
        return f'waypoint {wid} has no policy in this directory'

    def policy(self, wid):
        """The policy of waypoint ``wid``; KeyError (with the reason) if it has none."""
        if wid not in self.policies:
            raise KeyError(self.unavailable_reason(wid))
        return self.policies[wid]

    def waypoint_for(self, goal):
        """Id of the waypoint whose region holds ``goal`` (2,), or None."""
        return self.workspace.waypoint_for(goal)

    def velocity(self, p, goal):
        """Field velocity toward ``goal``, world frame, m/s, unsaturated.

        Parameters
        ----------
        p : array_like, shape (2,) or (N, 2)
            Robot positions, metres.
        goal : array_like, shape (2,)
            Goal inside a waypoint region, metres.

        Returns
        -------
        ndarray, shape (2,) or (N, 2)

        Raises
        ------
        ValueError
            If the goal lies in no waypoint region, or in the region of a waypoint that
            failed training.
        """
        goal = np.asarray(goal, dtype=float)
        if self._cache_goal is None or not np.array_equal(goal, self._cache_goal):
            wid = self.waypoint_for(goal)
            if wid is None:
                raise ValueError(f'goal {goal.tolist()} lies in no waypoint region')
            if wid not in self.policies:
                raise ValueError(f'goal {goal.tolist()}: {self.unavailable_reason(wid)}')
            policy = self.policies[wid]
            goals = goal.reshape(1, 2).copy()
            self._cache = (policy, goals, np.ascontiguousarray(policy.weights(goals)))
            self._cache_goal = goal.copy()
        policy, goals, weights = self._cache
        pts, single = as_points(p)
        out = policy.velocity_for(pts, np.zeros(len(pts), dtype=np.int64), goals, weights)
        return out[0] if single else out

    def transition_costs(self, kind='final'):
        """Transition costs stored in the manifest.

        Parameters
        ----------
        kind : str
            ``'final'`` or ``'initial'``.

        Returns
        -------
        ids : list of int
            Every waypoint of the workspace, failed ones included.
        costs : ndarray, shape (n, n)
            Row = start, column = goal; NaN on the diagonal, where a transition did not
            converge, and in the rows and columns of failed waypoints.
        """
        table = self.manifest.get('transition_costs', {})
        if kind not in table:
            raise KeyError(f'the manifest has no {kind!r} transition costs')
        return list(table['ids']), matrix_from_json(table[kind])

    # ------------------------------------------------------------------ files

    @classmethod
    def load(cls, directory):
        """Load and verify a policy directory.

        Raises
        ------
        PolicyError
            Missing directory or manifest, a file whose sha256 differs from the
            manifest, a workspace that does not match its hash, or arrays that do not
            fit the workspace.
        """
        directory = os.fspath(directory)
        manifest = read_manifest(directory)
        try:
            data = manifest['workspace']
            # written before corner_radius existed: absent keys meant the old defaults
            legacy = LEGACY_CORNERS if isinstance(data, dict) and \
                'corner_radius' not in data else None
            workspace = Workspace.from_dict(data, defaults=legacy)
        except KeyError:
            raise PolicyError(f'{directory}: the manifest has no workspace') from None
        except WorkspaceError as exc:
            raise PolicyError(f'{directory}: the manifest workspace is invalid: {exc}') from None
        if workspace.content_hash() != manifest.get('workspace_hash'):
            raise PolicyError(f'{directory}: the manifest workspace does not match its hash '
                              '(edited by hand?)')
        entries = manifest.get('waypoints')
        if not isinstance(entries, list) or not entries:
            raise PolicyError(f'{directory}: the manifest lists no waypoint policies')
        policies, failed = {}, {}
        for entry in entries:
            wid = entry.get('id') if isinstance(entry, dict) else None
            if wid not in workspace.waypoint_ids:
                raise PolicyError(f'{directory}: policy for waypoint {wid!r}, which the '
                                  'workspace does not have')
            if entry.get('status') == FAILED:
                failed[wid] = str(entry.get('error') or 'no safe policy was found')
                continue
            policy = load_policy_file(os.path.join(directory, str(entry.get('file'))),
                                      entry.get('sha256'))
            policies[wid] = policy
        # every waypoint has its own basis (refined where its safety needed it)
        return cls(workspace, policies, manifest, failed)

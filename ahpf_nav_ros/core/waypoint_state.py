"""A waypoint's training state between its stages, so that an interrupted run resumes it.

On 2,000-panel maps one waypoint trains for an hour or more on a core
(docs/performance.md): on gen-05 the safe initial policy alone took 4-55 minutes per
waypoint and each improvement round 22-67 (2026-12-22). The policy directory's checkpoint keeps
finished waypoints only, so a run stopped in the middle of such a waypoint lost all of
it. While a waypoint trains, its worker now keeps the state after the last finished
stage (the initial policy, then each improvement round) in
``in_progress/waypoint_<id>.npz`` of the policy directory, written atomically; a later
run with the same workspace, settings and seed continues from there and ends with the
same policy, to the bit, as a run that was never stopped. The file is removed once the
finished waypoint's files and the checkpoint are written (:func:`.pipeline.train_workspace`),
not before: a stop in between must not lose the waypoint.

Everything later stages depend on is in the file: the initial policy, the panel
refinements, the safety constraints (constraint points and cuts, margins, their ceilings,
each goal's DAQP multipliers, the last solution per goal that orders a round's goals),
and per round the current and best weights, the cost history and the random generator's
state (PGD draws its mini-batches from it). The normal
derivatives of the constraint points are computed again from the points (the compiled
kernel gives every row the same numbers whichever rows it is called with): they are
hundreds of megabytes on those maps.
"""

import io
import json
import os
from dataclasses import dataclass

import numpy as np

from ahpf_nav_ros.core.policy import FatasPolicy
from ahpf_nav_ros.core.policy_set import atomic_write, json_digest
from ahpf_nav_ros.core.safety import BoundarySample, SafetyConstraints

#: Bumped when the file's content changes meaning; files of other versions are ignored.
STATE_VERSION = 1
#: Subdirectory of the policy directory holding the states of unfinished waypoints.
STATE_DIR = 'in_progress'
#: The memo key a resumed solution carries: no fit has it, so it only orders goals
#: (:func:`.safety.raised_first`) and is never taken for a solve.
RESUMED = 'resumed'


def state_path(out_dir, wid):
    """Where a waypoint's state lives in a policy directory."""
    return os.path.join(os.fspath(out_dir), STATE_DIR, f'waypoint_{wid}.npz')


def state_key(workspace, config, seed, wid):
    """sha256 (hex) of what a waypoint's training depends on.

    Parameters
    ----------
    workspace : Workspace
    config : TrainingConfig
        As the run was started with (before any change of the goal grid).
    seed : int
    wid : int
    """
    return json_digest({'version': STATE_VERSION, 'workspace': workspace.content_hash(),
                        'training': config.to_dict(), 'seed': int(seed),
                        'waypoint': int(wid)})


@dataclass
class WaypointState:
    """What a waypoint's later stages need from its finished ones.

    Attributes
    ----------
    key : str
        :func:`state_key` of the run.
    refine : list of (ndarray, shape (P, 2), float)
        The panel refinements the initial policy needed: points (m) and radius (m).
    refinements : int
        Refinement steps, goal-grid steps included (the manifest's count).
    init_info : dict
        The initial policy's statistics, its ``constraints`` taken out.
    initial : FatasPolicy
    constraints : SafetyConstraints
        After the last finished stage.
    optimiser : dict or None
        After the last finished round (see :func:`.optimise.optimise_policy`'s
        ``resume``): ``round``, ``W_current``, ``W_best`` (shape (K_c + 1, K + H)),
        ``best_cost``, ``costs``, ``history``, ``timings``, ``search``, ``rng``,
        ``elapsed_s``.
        None: no round finished yet.
    elapsed_s : float
        Seconds the waypoint had trained for when the state was saved.
    """

    key: str
    refine: list
    refinements: int
    init_info: dict
    initial: FatasPolicy
    constraints: SafetyConstraints
    optimiser: dict = None
    elapsed_s: float = 0.0


def _constraint_arrays(constraints):
    out = {'c_points': constraints.sample.points, 'c_normals': constraints.sample.normals,
           'c_margins': constraints.margins, 'c_base': constraints.base,
           'c_row_scale': constraints.row_scale, 'c_ceiling': constraints.ceiling}
    meta = {'duals': None, 'memo': {}}
    if constraints.duals is not None:
        meta['duals'] = [d is not None for d in constraints.duals]
        for j, dual in enumerate(constraints.duals):
            if dual is not None:
                out[f'c_dual_{j}'] = dual
    for j, (key, row, dual) in constraints.memo.items():
        meta['memo'][str(j)] = {'margin': float(key[0]), 'rows': int(key[1]),
                                'dual': dual is not None}
        out[f'c_memo_row_{j}'] = row
        if dual is not None:
            out[f'c_memo_dual_{j}'] = dual
    return out, meta


def _constraints_from(arrays, meta, basis):
    sample = BoundarySample.on(basis, arrays['c_points'], arrays['c_normals'])
    duals = None
    if meta['duals'] is not None:
        duals = [arrays[f'c_dual_{j}'] if kept else None
                 for j, kept in enumerate(meta['duals'])]
    out = SafetyConstraints(sample, arrays['c_margins'], arrays['c_base'], duals,
                            arrays['c_row_scale'], ceiling=arrays['c_ceiling'])
    for j, entry in meta['memo'].items():
        dual = arrays[f'c_memo_dual_{j}'] if entry['dual'] else None
        out.memo[int(j)] = ((entry['margin'], entry['rows'], RESUMED),
                            arrays[f'c_memo_row_{j}'], dual)
    return out


def save_state(path, state):
    """Write a :class:`WaypointState` atomically (numeric arrays and one JSON text)."""
    arrays, c_meta = _constraint_arrays(state.constraints)
    arrays.update({f'p_{k}': v for k, v in state.initial.to_arrays().items()})
    meta = {'version': STATE_VERSION, 'key': state.key, 'refinements': state.refinements,
            'init_info': state.init_info, 'constraints': c_meta,
            'refine_radii': [float(r) for _, r in state.refine], 'optimiser': None,
            'elapsed_s': float(state.elapsed_s)}
    for i, (points, _) in enumerate(state.refine):
        arrays[f'r_points_{i}'] = np.asarray(points, dtype=float).reshape(-1, 2)
    if state.optimiser is not None:
        opt = dict(state.optimiser)
        arrays['o_W_current'] = opt.pop('W_current')
        arrays['o_W_best'] = opt.pop('W_best')
        meta['optimiser'] = opt
    arrays['meta'] = np.array(json.dumps(meta, default=_plain))
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    atomic_write(path, buffer.getvalue())


def _plain(value):
    # numpy scalars and arrays in the statistics
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f'{type(value).__name__} is not JSON serialisable')


def load_state(path, key):
    """The state at ``path`` if it belongs to the run with ``key``.

    The constraints' normal derivatives are computed from the initial policy's basis,
    the basis they were first computed with.

    Returns
    -------
    (WaypointState, str) or (None, str)
        The state and ``''``; or None and why the file is not used (``''`` when there is
        none).
    """
    if not os.path.isfile(path):
        return None, ''
    try:
        with np.load(path, allow_pickle=False) as stored:
            arrays = {k: stored[k] for k in stored.files}
        meta = json.loads(str(arrays.pop('meta')))
        if meta.get('version') != STATE_VERSION or meta.get('key') != key:
            return None, 'from other settings, a changed workspace or another version'
        initial = FatasPolicy.from_arrays({k[2:]: v for k, v in arrays.items()
                                           if k.startswith('p_')})
        refine = [(arrays[f'r_points_{i}'], radius)
                  for i, radius in enumerate(meta['refine_radii'])]
        optimiser = meta['optimiser']
        if optimiser is not None:
            optimiser = dict(optimiser, W_current=arrays['o_W_current'],
                             W_best=arrays['o_W_best'])
        constraints = _constraints_from(arrays, meta['constraints'], initial.basis)
    except Exception as exc:  # noqa: BLE001 - whatever is wrong with it, train afresh
        return None, f'unreadable ({type(exc).__name__}: {exc})'
    return WaypointState(key, refine, meta['refinements'], meta['init_info'], initial,
                         constraints, optimiser, meta['elapsed_s']), ''


def clear_states(out_dir, finished, temporary=False):
    """Remove the states of finished waypoints, then the state directory if it is empty.

    A waypoint whose worker died keeps its state for the next run.

    Parameters
    ----------
    out_dir : str or os.PathLike
        The policy directory.
    finished : iterable of int
        Waypoint ids whose files are written.
    temporary : bool
        Also the temporary files of writes a kill interrupted: only when no worker is
        writing (another's write in progress would lose its file).
    """
    directory = os.path.join(os.fspath(out_dir), STATE_DIR)
    names = {f'waypoint_{wid}.npz' for wid in finished}
    try:
        present = os.listdir(directory)
    except OSError:
        return
    for name in present:
        if name in names or (temporary and name.startswith('.tmp-')):
            try:
                os.unlink(os.path.join(directory, name))
            except OSError:
                pass
    try:
        os.rmdir(directory)
    except OSError:
        pass

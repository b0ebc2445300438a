"""A colcon build installs what ``ros2 run ahpf_nav_ros <node>`` resolves.

``ros2 run`` looks the package up in the ament index (``share/ament_index/resource_index/
packages/<pkg>`` under a prefix of ``AMENT_PREFIX_PATH``) and runs the executable file
``<prefix>/lib/<pkg>/<name>``. The build goes to a temporary directory, run from there, so
the repository gets no build/, install/ or log/ directory.
"""

import os
import shutil
import subprocess
import sys

import pytest

from ros_testing import allocate_domain_id, REPO, ros_env

EXECUTABLES = ('planner_node', 'mission_node', 'sim_node', 'train_policies',
               'evaluate_policies')


@pytest.fixture(scope='module')
def install(tmp_path_factory):
    colcon = os.path.join(os.path.dirname(sys.executable), 'colcon')
    if not os.path.exists(colcon):
        colcon = shutil.which('colcon')
    assert colcon, 'colcon not found next to the interpreter or on PATH'
    tmp = tmp_path_factory.mktemp('colcon')
    before = set(os.listdir(REPO))
    result = subprocess.run(
        [colcon, '--log-base', str(tmp / 'log'), 'build', '--base-paths', REPO,
         '--build-base', str(tmp / 'build'), '--install-base', str(tmp / 'install')],
        cwd=tmp, capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stdout + result.stderr
    return tmp / 'install', before


def test_executables_and_ament_index_marker_are_installed(install):
    prefix = install[0] / 'ahpf_nav_ros'
    marker = prefix / 'share' / 'ament_index' / 'resource_index' / 'packages' / 'ahpf_nav_ros'
    assert marker.is_file()
    for name in EXECUTABLES:
        path = prefix / 'lib' / 'ahpf_nav_ros' / name
        assert path.is_file(), path
        assert os.access(path, os.X_OK), path
    assert (prefix / 'share' / 'ahpf_nav_ros' / 'package.xml').is_file()
    params = {p.name for p in (prefix / 'share' / 'ahpf_nav_ros' / 'params').iterdir()}
    assert {'planner.yaml', 'mission.yaml', 'sim.yaml'} <= params


def test_ament_index_resolves_the_installed_executable(install):
    # The lookup ros2run performs, through ament_index_python.
    from ament_index_python.packages import get_package_prefix

    env_prefix = str(install[0] / 'ahpf_nav_ros')
    old = os.environ.get('AMENT_PREFIX_PATH')
    os.environ['AMENT_PREFIX_PATH'] = env_prefix
    try:
        prefix = get_package_prefix('ahpf_nav_ros')
    finally:
        if old is None:
            del os.environ['AMENT_PREFIX_PATH']
        else:
            os.environ['AMENT_PREFIX_PATH'] = old
    assert prefix == env_prefix


def test_installed_planner_runs_and_reports_a_missing_policy(install, tmp_path):
    # The installed console script imports the installed package and reaches main():
    # without a policy it must fail with one clear message and a non-zero status.
    prefix = install[0] / 'ahpf_nav_ros'
    site = next((prefix / 'lib').glob('python3*/site-packages'))
    env = ros_env(allocate_domain_id())
    env['PYTHONPATH'] = str(site)
    result = subprocess.run(
        [str(prefix / 'lib' / 'ahpf_nav_ros' / 'planner_node'), '--ros-args', '-p',
         f'policy_dir:={tmp_path / "absent"}'], env=env, cwd=tmp_path, capture_output=True,
        text=True, timeout=60)
    assert result.returncode == 1
    assert 'cannot start: policy_dir' in result.stderr + result.stdout


def test_repository_is_left_clean(install):
    after = set(os.listdir(REPO))
    assert not {'build', 'install', 'log'} & (after - install[1])

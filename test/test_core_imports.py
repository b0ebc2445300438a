"""``ahpf_nav_ros.core`` stays importable without ROS, matplotlib or OMPL.

Two independent checks: every core module is imported in a fresh interpreter and the
forbidden packages must then be absent from ``sys.modules`` (this catches indirect
imports); and an AST scan of the sources finds every import statement, including ones
inside functions that a plain import would not execute.
"""

import ast
import json
import os
import pkgutil
import subprocess
import sys

import ahpf_nav_ros.core

CORE_DIR = os.path.dirname(ahpf_nav_ros.core.__file__)
REPO = os.path.dirname(os.path.dirname(CORE_DIR))

# ROS client libraries, message packages and tooling, plus the heavy optional extras
FORBIDDEN = ('rclpy', 'rcl', 'rcl_interfaces', 'rclpy_message_converter', 'rosidl_runtime_py',
             'rosidl_parser', 'rosidl_generator_py', 'rmw', 'rpyutils', 'launch',
             'launch_ros', 'launch_testing', 'ament_index_python', 'tf2_ros', 'tf2_py',
             'geometry_msgs', 'nav_msgs', 'std_msgs', 'sensor_msgs', 'builtin_interfaces',
             'action_msgs', 'unique_identifier_msgs', 'matplotlib', 'ompl')
FORBIDDEN_PREFIXES = ('rclpy', 'rosidl', 'rcl_', 'ros2', 'tf2')
# the core must not reach up into the layers above it either
UPPER_LAYERS = ('ahpf_nav_ros.ros', 'ahpf_nav_ros.cli', 'ahpf_nav_ros.evaluation')


def core_modules():
    names = sorted(m.name for m in pkgutil.iter_modules([CORE_DIR]))
    assert {'workspace', 'basis', 'policy', 'qp', 'safety', 'rollout', 'policy_set',
            'pipeline'} <= set(names)
    return ['ahpf_nav_ros.core'] + [f'ahpf_nav_ros.core.{n}' for n in names]


def is_forbidden(name):
    top = name.split('.')[0]
    return top in FORBIDDEN or top.startswith(FORBIDDEN_PREFIXES) or any(
        name == layer or name.startswith(layer + '.') for layer in UPPER_LAYERS)


def test_importing_every_core_module_loads_no_ros_matplotlib_or_ompl():
    modules = core_modules()
    code = ('import importlib, json, sys\n'
            f'for name in {modules!r}:\n'
            '    importlib.import_module(name)\n'
            'print(json.dumps(sorted(sys.modules)))\n')
    env = dict(os.environ)
    env['PYTHONPATH'] = REPO + os.pathsep + env.get('PYTHONPATH', '')
    out = subprocess.run([sys.executable, '-c', code], cwd=REPO, env=env, check=True,
                         capture_output=True, text=True, timeout=120)
    loaded = json.loads(out.stdout.strip().splitlines()[-1])
    assert set(modules) <= set(loaded)
    bad = sorted(name for name in loaded if is_forbidden(name))
    assert not bad, f'core imports pulled in: {bad}'


def test_forbidden_names_are_detected():
    """The filter itself: it must flag what it is meant to flag."""
    for name in ('rclpy', 'rclpy.node', 'geometry_msgs.msg', 'matplotlib.pyplot', 'ompl',
                 'ompl.geometric', 'rosidl_runtime_py', 'tf2_ros', 'ahpf_nav_ros.ros.planner_node',
                 'ahpf_nav_ros.evaluation'):
        assert is_forbidden(name), name
    for name in ('numpy', 'scipy.sparse', 'shapely', 'osqp', 'numba', 'yaml',
                 'ahpf_nav_ros.core.qp', 'ahpf_nav_ros.rosette'):
        assert not is_forbidden(name), name


def imported_names(tree, module):
    """Absolute names of every module an AST imports (relative imports resolved)."""
    package = module.rsplit('.', 1)[0]
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield alias.name, node.lineno
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.rsplit('.', node.level - 1)[0] if node.level > 1 else package
                name = f'{base}.{node.module}' if node.module else base
            else:
                name = node.module
            yield name, node.lineno
            for alias in node.names:
                yield f'{name}.{alias.name}', node.lineno


def call_name(node):
    func = node.func
    if isinstance(func, ast.Attribute):
        return func.attr
    return func.id if isinstance(func, ast.Name) else None


def test_core_sources_have_no_forbidden_import_statements():
    found = []
    for module in core_modules():
        rel = module.split('.')[2:] or ['__init__']
        path = os.path.join(CORE_DIR, *rel) + '.py'
        with open(path, encoding='utf-8') as stream:
            tree = ast.parse(stream.read(), filename=path)
        for name, line in imported_names(tree, module):
            if is_forbidden(name):
                found.append(f'{os.path.relpath(path, REPO)}:{line}: {name}')
        # dynamic imports by string would slip past the scan
        for node in ast.walk(tree):
            if isinstance(node, ast.Call) and call_name(node) in ('import_module',
                                                                  '__import__'):
                args = [a.value for a in node.args if isinstance(a, ast.Constant)]
                if any(isinstance(a, str) and is_forbidden(a) for a in args):
                    found.append(f'{os.path.relpath(path, REPO)}:{node.lineno}: {args}')
    assert not found, 'forbidden imports in core:\n' + '\n'.join(found)


def test_public_api_is_importable_from_core():
    """README's promise: ``from ahpf_nav_ros.core import PolicySet, Workspace``."""
    code = ('from ahpf_nav_ros.core import PolicySet, Workspace, TrainingConfig\n'
            'import ahpf_nav_ros.core as core\n'
            'assert PolicySet.__module__ == "ahpf_nav_ros.core.policy_set"\n'
            'assert Workspace.__module__ == "ahpf_nav_ros.core.workspace"\n'
            'assert set(core.__all__) <= set(dir(core))\n'
            'try:\n'
            '    core.NoSuchThing\n'
            'except AttributeError:\n'
            '    pass\n'
            'else:\n'
            '    raise SystemExit("missing AttributeError")\n')
    subprocess.run([sys.executable, '-c', code], check=True)

"""The linter as a test: `ruff check` (pyflakes and pycodestyle, settings in ruff.toml) on every Python file."""

import os
import re
import shutil
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_ruff_finds_nothing():
    ruff = shutil.which('ruff', path=os.path.dirname(sys.executable)) or shutil.which('ruff')
    assert ruff, 'ruff is not installed: bash scripts/setup.sh installs it (requirements.txt)'
    out = subprocess.run([ruff, 'check', '--no-cache', '--output-format', 'concise', '.'], cwd=ROOT,
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stdout + out.stderr


def test_every_test_of_real_nodes_runs_alone():
    # scripts/test.sh runs the unmarked tests on parallel workers; a module that starts ROS nodes (ros_helpers)
    # must carry the wall_clock mark (conftest), or its timers and discovery would share the CPUs with them
    here = os.path.join(ROOT, 'test')
    unmarked = []
    for name in sorted(os.listdir(here)):
        if name.startswith('test_') and name.endswith('.py'):
            with open(os.path.join(here, name), encoding='utf-8') as f:
                text = f.read()
            if re.search(r'^from ros_helpers import', text, re.M) and \
                    not re.search(r'^pytestmark = pytest\.mark\.wall_clock', text, re.M):
                unmarked.append(name)
    assert not unmarked, f'modules with ROS nodes but without pytestmark = pytest.mark.wall_clock: {unmarked}'

"""colcon builds the ament_python install layout that `ros2 run uaman ...` uses."""

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope='module')
def install(tmp_path_factory):
    """Return the install directory of a ``colcon build`` of this repository (skip without colcon)."""
    colcon = shutil.which('colcon') or str(Path(sys.executable).with_name('colcon'))
    if not Path(colcon).exists():
        pytest.skip('colcon is not installed (pip install colcon-common-extensions)')
    ws = tmp_path_factory.mktemp('ws')
    (ws / 'src').mkdir()
    shutil.copytree(ROOT, ws / 'src' / 'uaman',
                    ignore=shutil.ignore_patterns('.git', '.venv', 'build', 'install', 'log', 'runs',
                                                  '*.egg-info', '__pycache__'))
    res = subprocess.run([colcon, 'build', '--base-paths', 'src'], cwd=ws, capture_output=True,
                         text=True, timeout=300)
    assert res.returncode == 0, res.stdout + res.stderr
    return ws / 'install'


def test_install_layout(install):
    """A colcon build installs the executables, package.xml, the ament index entry, configs, launch file."""
    pkg = install / 'uaman'
    for exe in ('plant', 'trajectory', 'controller'):
        assert os.access(pkg / 'lib' / 'uaman' / exe, os.X_OK), exe
    assert (pkg / 'share' / 'uaman' / 'package.xml').is_file()
    assert (pkg / 'share' / 'ament_index' / 'resource_index' / 'packages' / 'uaman').is_file()
    assert (pkg / 'share' / 'uaman' / 'config' / 'acrobot.yaml').is_file()
    assert (pkg / 'share' / 'uaman' / 'launch' / 'uaman.launch.py').is_file()


def test_installed_executable_starts_with_ros_args(install, domain):
    """Installed executable starts with ROS args."""
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    config = install / 'uaman' / 'share' / 'uaman' / 'config' / 'planar.yaml'
    cmd = (f'source {install}/setup.bash && exec {install}/uaman/lib/uaman/plant '
           f'--ros-args --params-file {config} -p mode:=lockstep')
    proc = subprocess.Popen(['bash', '-c', cmd], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    lines = []
    t0 = time.monotonic()
    while time.monotonic() - t0 < 30:
        line = proc.stdout.readline()
        lines.append(line)
        if 'waiting for a controller' in line or not line:
            break
    proc.send_signal(signal.SIGINT)
    out, _ = proc.communicate(timeout=20)
    text = ''.join(lines) + out
    assert 'planar (default), euler at dt = 0.001 s, mode lockstep' in text, text
    assert proc.returncode == 0, text
    # the installed executable imports the installed package, not the checkout
    res = subprocess.run(['bash', '-c', f'source {install}/setup.bash && {sys.executable} -c '
                          '"import uaman_sim; print(uaman_sim.__file__)"'],
                         capture_output=True, text=True, env=env, cwd=install)
    assert str(install) in res.stdout, res.stdout + res.stderr

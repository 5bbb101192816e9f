"""Lint as ROS packages do (ament_flake8 / ament_pep257 settings from setup.cfg)."""
import pathlib
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
TARGETS = [t for t in ('monet_ros', 'test', 'launch', 'setup.py', 'tools') if (ROOT / t).exists()]


@pytest.mark.slow
def test_flake8():
    """Every source file passes flake8 with 99 columns and single quotes."""
    proc = subprocess.run([sys.executable, '-m', 'flake8', *TARGETS], cwd=ROOT,
                          capture_output=True, text=True)
    assert proc.returncode == 0, 'flake8 found problems:\n' + proc.stdout + proc.stderr


@pytest.mark.slow
def test_pep257():
    """Docstrings follow PEP 257 (module, class and public function docstrings present)."""
    proc = subprocess.run([sys.executable, '-m', 'pydocstyle', 'monet_ros', 'setup.py'],
                          cwd=ROOT, capture_output=True, text=True)
    assert proc.returncode == 0, 'pydocstyle found problems:\n' + proc.stdout + proc.stderr


def test_lint_checks_what_ament_flake8_checks(tmp_path):
    """The quote and google import-order plugins are active: a file breaking both is caught."""
    bad = tmp_path / 'bad.py'
    bad.write_text('import sys\nimport os\n\nprint(sys, os, "x")\n')
    proc = subprocess.run([sys.executable, '-m', 'flake8', '--config', str(ROOT / 'setup.cfg'),
                           str(bad)], cwd=ROOT, capture_output=True, text=True)
    codes = {line.split()[1] for line in proc.stdout.splitlines() if line.strip()}
    assert {'I100', 'Q000'} <= codes, proc.stdout + proc.stderr

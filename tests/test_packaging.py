"""A non-editable install carries the default model and the example pairs."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SKIP = shutil.ignore_patterns(
    ".git", ".venv", "runs", "out", "build", "dist", "*.egg-info", "__pycache__", ".*_cache"
)


def test_a_wheel_installs_the_default_model_and_the_examples(tmp_path):
    """Built as pip builds the editable install: in isolation, with the build backend from
    the package registry (or pip's cache)."""
    source = tmp_path / "source"
    shutil.copytree(ROOT, source, ignore=SKIP)
    pip = [sys.executable, "-m", "pip", "-q"]
    subprocess.run(
        [*pip, "wheel", str(source), "--no-deps", "-w", tmp_path],
        check=True,
    )
    (wheel,) = tmp_path.glob("*.whl")
    site = tmp_path / "site"
    subprocess.run([*pip, "install", "--no-deps", "--target", site, wheel], check=True)
    probe = (
        "from matchers.registry import TINY_ELOFTR, create_matcher\n"
        "from app.ui import EXAMPLES_DIR\n"
        "create_matcher('eloftr-tiny')\n"
        "print(TINY_ELOFTR, TINY_ELOFTR.is_file())\n"
        "print(EXAMPLES_DIR, len(list(EXAMPLES_DIR.glob('*.jpg'))))\n"
    )
    result = subprocess.run(
        [sys.executable, "-c", probe],
        env={**os.environ, "PYTHONPATH": str(site)},
        cwd=tmp_path,
        capture_output=True,
        text=True,
        check=True,
    )
    model_line, examples_line = result.stdout.split("\n")[:2]
    assert model_line == f"{site}/assets/eloftr_tiny/model.safetensors True"
    assert examples_line.startswith(f"{site}/assets/examples ")
    assert int(examples_line.split()[-1]) >= 6

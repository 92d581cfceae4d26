"""The repository holds source: no built artefact is ever tracked."""

from __future__ import annotations

import pathlib
import re
import shutil
import subprocess

import pytest

TOP = pathlib.Path(__file__).resolve().parent.parent
#: Wheels, archives, shared objects and byte code: what a build or an install leaves behind.
ARTEFACT = re.compile(r"\.(whl|tar\.gz|tgz|zip|so|so\.\d+|pyc|pyo|egg)$|(^|/)__pycache__/")


def _tracked() -> list[str]:
    if shutil.which("git") is None or not (TOP / ".git").exists():
        pytest.skip("not a git checkout: nothing tracked to check")
    out = subprocess.run(["git", "-C", str(TOP), "ls-files", "-z"], capture_output=True,
                         check=True)
    return [p for p in out.stdout.decode().split("\0") if p]


def test_no_built_artefact_is_tracked():
    tracked = _tracked()
    assert tracked, "git lists no files"
    artefacts = [p for p in tracked if ARTEFACT.search(p)]
    assert not artefacts, f"built artefacts tracked in git: {artefacts}"


def test_the_pattern_knows_an_artefact():
    assert ARTEFACT.search("ruff-0.17.7-py3-none-manylinux2014_x86_64.whl")
    assert ARTEFACT.search("agent/__pycache__/app.cpython-311.pyc")
    assert not ARTEFACT.search("agent/app.py")

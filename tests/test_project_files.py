"""The project files a user and a packager read: licence, citation, changelog, one version."""

from __future__ import annotations

import re
import tomllib
from importlib import metadata
from pathlib import Path

import uavtrack_env

ROOT = Path(__file__).resolve().parents[1]


def test_the_version_lives_in_one_place():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    assert "version" not in project and "version" in project["dynamic"]
    assert re.fullmatch(r"\d+\.\d+\.\d+", uavtrack_env.__version__)
    # the installed metadata (pip install -e .) was read from the package
    assert metadata.version("uavtrack") == uavtrack_env.__version__
    cff = (ROOT / "CITATION.cff").read_text()
    assert re.search(rf"^version: {re.escape(uavtrack_env.__version__)}$", cff, re.M)


def test_licence_is_spdx_and_shipped():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    assert project["license"] == "MIT" and project["license-files"] == ["LICENSE"]
    assert (ROOT / "LICENSE").read_text().startswith("MIT License")
    assert re.search(r"^license: MIT$", (ROOT / "CITATION.cff").read_text(), re.M)


def test_citation_names_the_paper_and_changelog_has_the_release():
    cff = (ROOT / "CITATION.cff").read_text()
    assert cff.startswith("cff-version: 1.2.0") and "Defence Technology" in cff
    assert f"## {uavtrack_env.__version__} " in (ROOT / "CHANGELOG.md").read_text()

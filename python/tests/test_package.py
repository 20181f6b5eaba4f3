"""The package as Python's tools see it: its version (the Cargo workspace's),
its type annotations (``py.typed``, checked by mypy) and its console script."""

from __future__ import annotations

import importlib.metadata
import importlib.resources
import subprocess
import sys
import tomllib
from pathlib import Path

import rigstack
from conftest import ROOT


def _toml(path: Path) -> dict:
    with open(path, "rb") as f:
        return tomllib.load(f)


def test_the_package_version_is_the_cargo_workspaces_and_rigstack_version_reports_it():
    workspace = _toml(ROOT / "Cargo.toml")["workspace"]["package"]["version"]
    pyproject = _toml(ROOT / "python" / "pyproject.toml")["project"]["version"]
    assert pyproject == workspace, (
        f"python/pyproject.toml says {pyproject}, the Cargo workspace {workspace}: "
        "a release changes both"
    )
    assert importlib.metadata.version("rigstack") == workspace, "reinstall the package"
    assert rigstack.__version__ == workspace


def test_every_crate_takes_the_workspace_version():
    root = _toml(ROOT / "Cargo.toml")
    manifests = [ROOT / "Cargo.toml"] + [
        ROOT / member / "Cargo.toml" for member in root["workspace"]["members"]
    ]
    assert len(manifests) > 20
    for manifest in manifests:
        version = _toml(manifest)["package"]["version"]
        assert version == {"workspace": True}, f"{manifest}: version = {version!r}"


def test_the_installed_package_is_marked_typed_and_its_annotations_check_with_mypy(tmp_path):
    assert (importlib.resources.files("rigstack") / "py.typed").is_file()
    # mypy --strict (python/pyproject.toml's [tool.mypy]) over the package.
    result = subprocess.run(
        [sys.executable, "-m", "mypy", "--cache-dir", str(tmp_path)],
        cwd=ROOT / "python",
        capture_output=True,
        text=True,
    )
    assert result.returncode == 0, result.stdout + result.stderr
    assert result.stdout.startswith("Success: no issues found"), result.stdout


def test_rigstack_watch_is_the_console_script_of_the_live_view():
    scripts = importlib.metadata.entry_points(group="console_scripts", name="rigstack-watch")
    assert [s.value for s in scripts] == ["rigstack.watch:main"]
    script = Path(sys.executable).parent / "rigstack-watch"
    result = subprocess.run([str(script), "--help"], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    assert result.stdout.startswith("usage: rigstack-watch "), result.stdout
    assert "--config" in result.stdout

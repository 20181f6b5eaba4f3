"""What the package's tests need from the Rust side, made here when the
environment does not hand it in.

``pytest python/tests`` (from the workspace root, in a venv with the package
installed) builds the workspace's binaries with cargo and makes every input
itself, once per session, in a temporary directory:

- ``RIGSTACK_BIN_DIR``: the directory of ``rig`` and the set's binaries;
  else ``cargo build --workspace --bins`` and ``target/debug``;
- ``RIGSTACK_LAYOUTS``: the Rust layouts' JSON; else ``cargo run -p rig-msgs
  --example layouts``;
- ``RIGSTACK_RUN_DIR``: the directory of a lockstep ``rig test
  config/scenarios/abs-stop.toml``; else that run, here.

``tests/python.rs`` (``cargo test --test python``) hands in all three. The
realtime runs of the live tests are started here either way, one at a time.
Nothing is skipped: a tool that is missing fails the test that needs it,
saying what to install.
"""

from __future__ import annotations

import itertools
import json
import os
import shutil
import subprocess
from pathlib import Path
from typing import Dict, Iterator, List, NamedTuple, Optional

import pytest

ROOT = Path(__file__).resolve().parents[2]
_RUNS = itertools.count()


def _cargo() -> str:
    cargo = os.environ.get("CARGO") or shutil.which("cargo")
    if not cargo:
        pytest.fail(
            "cargo is not on PATH: the tests build the workspace's binaries with it "
            "(install Rust with rustup, https://rustup.rs), or set RIGSTACK_BIN_DIR, "
            "RIGSTACK_LAYOUTS and RIGSTACK_RUN_DIR to what `cargo test --test python` makes"
        )
    return cargo


def _run_cargo(args: List[str], what: str) -> subprocess.CompletedProcess:
    result = subprocess.run([_cargo(), *args], cwd=ROOT, capture_output=True, text=True)
    if result.returncode != 0:
        pytest.fail(
            f"{what}: cargo {' '.join(args)} failed ({result.returncode}):\n{result.stderr}"
        )
    return result


def _env_path(name: str) -> Optional[Path]:
    value = os.environ.get(name)
    return Path(value) if value else None


@pytest.fixture(scope="session")
def bin_dir() -> Path:
    """The directory of ``rig`` and the set's binaries, built fresh unless handed in."""
    given = _env_path("RIGSTACK_BIN_DIR")
    if given is not None:
        return given
    _run_cargo(["build", "--workspace", "--bins"], "building the workspace's binaries")
    metadata = _run_cargo(
        ["metadata", "--format-version", "1", "--no-deps"], "finding the target directory"
    )
    return Path(json.loads(metadata.stdout)["target_directory"]) / "debug"


@pytest.fixture(scope="session")
def layouts_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The JSON of ``cargo run -q -p rig-msgs --example layouts``."""
    given = _env_path("RIGSTACK_LAYOUTS")
    if given is not None:
        return given
    out = _run_cargo(
        ["run", "-q", "-p", "rig-msgs", "--example", "layouts"], "the Rust layouts' example"
    )
    path = tmp_path_factory.mktemp("layouts") / "layouts.json"
    path.write_text(out.stdout)
    return path


class Ipc(NamedTuple):
    """An iceoryx2 prefix and root of one run's own, so runs never meet."""

    prefix: str
    root: str

    @property
    def ctl_socket(self) -> str:
        return self.root.rstrip("/") + ".sock"

    def shm_leftovers(self) -> List[str]:
        return sorted(n for n in os.listdir("/dev/shm") if n.startswith(self.prefix))

    def remove(self) -> None:
        """Everything of this prefix (the test's own) and the root."""
        for name in self.shm_leftovers():
            try:
                os.unlink(os.path.join("/dev/shm", name))
            except OSError:
                pass
        shutil.rmtree(self.root, ignore_errors=True)
        try:
            os.unlink(self.ctl_socket)
        except OSError:
            pass


def isolation(tag: str) -> Ipc:
    run_id = f"{tag}{os.getpid()}_{next(_RUNS)}"
    # Unix socket paths end at ~108 bytes: the root stays short.
    return Ipc(prefix=f"{run_id}_", root=f"/tmp/{run_id}/")


def rig_command(bin_dir: Path, *args: str) -> List[str]:
    return [str(bin_dir / "rig"), *args]


def rig_env() -> Dict[str, str]:
    env = dict(os.environ, RUST_LOG="warn")
    # A rig that sees CARGO builds the binaries again
    # (services/supervisor/src/binaries.rs); they are built.
    env.pop("CARGO", None)
    return env


def rig_test(
    bin_dir: Path, scenario: str, out: Path, ipc: Ipc, *extra: str, **popen: object
) -> subprocess.Popen:
    """A ``rig test config/scenarios/SCENARIO.toml`` writing to ``out``, running."""
    args = rig_command(
        bin_dir,
        "test",
        f"config/scenarios/{scenario}.toml",
        "--out",
        str(out),
        "--ipc-prefix",
        ipc.prefix,
        "--ipc-root",
        ipc.root,
        "--ctl-socket",
        ipc.ctl_socket,
        *extra,
    )
    return subprocess.Popen(args, cwd=ROOT, env=rig_env(), **popen)  # type: ignore[call-overload]


@pytest.fixture(scope="session")
def run_dir(bin_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The directory of a lockstep ``rig test`` of abs-stop: its
    ``recording.mcap`` and ``summary.json``."""
    given = _env_path("RIGSTACK_RUN_DIR")
    if given is not None:
        return given
    out = tmp_path_factory.mktemp("abs-stop")
    ipc = isolation("pyrec")
    rig = rig_test(
        bin_dir,
        "abs-stop",
        out,
        ipc,
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    stdout, stderr = rig.communicate()
    leftovers = ipc.shm_leftovers()
    ipc.remove()
    if rig.returncode != 0:
        pytest.fail(f"rig test abs-stop: exit {rig.returncode}\n{stdout}\n{stderr}")
    assert not leftovers, f"the run left in /dev/shm: {leftovers}"
    return out


@pytest.fixture
def ipc() -> Iterator[Ipc]:
    """A run's own iceoryx2 prefix and root, removed after the test."""
    ipc = isolation("py")
    yield ipc
    ipc.remove()


@pytest.fixture
def processes() -> Iterator[List[subprocess.Popen]]:
    """Processes a test starts: any still running after it (a test that
    failed half-way) are killed."""
    started: List[subprocess.Popen] = []
    yield started
    for process in started:
        if process.poll() is None:
            process.kill()
            process.communicate()

"""What the tests of the package need from the Rust side, by environment:
``tests/python.rs`` (``cargo test --test python``) sets them. A test whose
input is missing fails and says so: none is skipped."""

import os

import pytest


def required_env(name: str, what: str) -> str:
    value = os.environ.get(name)
    if not value:
        pytest.fail(
            f"{name} is not set: it names {what}. These tests run from "
            "`cargo test --test python` (tests/python.rs), which sets it."
        )
    return value

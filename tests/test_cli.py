"""The CLI's start-up: one JAX device per core the process may use."""

import os
import sys

import pytest

from rtc import cli

FLAG = "--xla_force_host_platform_device_count"


@pytest.fixture
def before_jax(monkeypatch: pytest.MonkeyPatch) -> pytest.MonkeyPatch:
    """As if JAX were not yet imported and no device count were set (both restored afterwards)."""
    monkeypatch.delitem(sys.modules, "jax")
    monkeypatch.setenv("XLA_FLAGS", "--xla_cpu_enable_fast_math=false")
    return monkeypatch


@pytest.mark.skipif(not hasattr(os, "sched_getaffinity"), reason="needs an OS with affinity masks")
def test_a_process_pinned_to_one_core_gets_one_device(before_jax: pytest.MonkeyPatch) -> None:
    before_jax.setattr(os, "sched_getaffinity", lambda pid: {3})
    before_jax.setattr(os, "cpu_count", lambda: 8)
    cli.use_every_core()
    assert os.environ["XLA_FLAGS"] == f"--xla_cpu_enable_fast_math=false {FLAG}=1"


@pytest.mark.skipif(not hasattr(os, "sched_getaffinity"), reason="needs an OS with affinity masks")
def test_every_allowed_core_becomes_a_device(before_jax: pytest.MonkeyPatch) -> None:
    before_jax.setattr(os, "sched_getaffinity", lambda pid: {0, 1, 2})
    cli.use_every_core()
    assert os.environ["XLA_FLAGS"].endswith(f"{FLAG}=3")


def test_a_device_count_already_set_is_kept(before_jax: pytest.MonkeyPatch) -> None:
    before_jax.setenv("XLA_FLAGS", f"{FLAG}=5")
    cli.use_every_core()
    assert os.environ["XLA_FLAGS"] == f"{FLAG}=5"


def test_nothing_changes_once_jax_is_running(monkeypatch: pytest.MonkeyPatch) -> None:
    import jax  # noqa: F401  (the point: JAX already started)

    monkeypatch.delenv("XLA_FLAGS", raising=False)
    cli.use_every_core()
    assert "XLA_FLAGS" not in os.environ

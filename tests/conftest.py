"""Shared fixtures: the Figure-2 obstacle scenario with a previous chunk committed to one mode.

Also one JAX compilation cache per test run, shared by every xdist worker and every subprocess a
test starts: the tests build many closures (a rollout function per method, a sampler per
schedule) whose programs are identical, and without a persistent cache each is compiled again.
(What it saved: docs/notes/2026-12-17-test-suite-time.md.)
The cache is keyed by the program, the JAX version and the devices, so a hit is the executable
a fresh compile would give; it lives in a temporary folder removed when the run ends, and a run
that sets ``JAX_COMPILATION_CACHE_DIR`` itself keeps its own.

And the files marked ``heavy`` (minutes each) are collected first. ``make test`` runs
``--dist loadfile --no-loadscope-reorder``: xdist hands the files to its workers in collection
order as they free up, so the long files start at once and the short ones fill in at the end.
xdist's default order (most tests first) put the Kinetix files, which hold few but long tests,
last, and one worker ran them alone at the end.
"""

import dataclasses
import os
import shutil
import tempfile

import jax
import jax.numpy as jnp
import pytest

from rtc.models.analytic import obstacle_field

_CACHE_ENV = "JAX_COMPILATION_CACHE_DIR"
# every compile is cached, also the short ones: most of the tests' compiles take under a second
_CACHE_SETTINGS = {
    "jax_persistent_cache_min_compile_time_secs": 0.0,
    "jax_persistent_cache_min_entry_size_bytes": 0,
}
_OWNED_CACHE: list[str] = []  # the folder this process made (the controller's), removed at the end


def pytest_configure(config: pytest.Config) -> None:
    """Point JAX at the run's compilation cache; xdist workers and subprocesses inherit the env."""
    if _CACHE_ENV not in os.environ:  # the controller (or a run without xdist) makes the folder
        os.environ[_CACHE_ENV] = tempfile.mkdtemp(prefix="rtc-tests-jax-cache-")
        _OWNED_CACHE.append(os.environ[_CACHE_ENV])
    jax.config.update("jax_compilation_cache_dir", os.environ[_CACHE_ENV])
    for name, value in _CACHE_SETTINGS.items():
        # JAX reads each option's upper-case name: a value set there wins, here and in subprocesses alike
        jax.config.update(name, type(value)(os.environ.setdefault(name.upper(), str(value))))


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Heavy files first; a stable sort, so each file's tests stay together and in order."""
    items.sort(key=lambda item: item.get_closest_marker("heavy") is None)


def pytest_unconfigure(config: pytest.Config) -> None:
    for path in _OWNED_CACHE:
        shutil.rmtree(path, ignore_errors=True)


@dataclasses.dataclass(frozen=True)
class Scenario:
    field: object
    obs: jax.Array  # phase of the new chunk [batch]
    prev_chunk: jax.Array  # previous chunk, shifted to the new chunk's steps [batch, H, 2]
    prev_mode: int
    d: int
    s: int
    horizon: int


@pytest.fixture(scope="session")
def scenario() -> Scenario:
    """The previous chunk (phase 4, mode 2: above, highest clearance) has run s = 5 steps; d = 3."""
    horizon, d, s, batch = 16, 3, 5, 256
    field = obstacle_field(horizon)
    prev_phase = jnp.full((batch,), 4.0)
    prev_full = field.means_fn(prev_phase)[:, 2]
    prev_full = prev_full + 0.05 * jax.random.normal(jax.random.key(1), prev_full.shape)
    shifted = jnp.concatenate([prev_full[:, s:], jnp.zeros_like(prev_full[:, :s])], axis=1)
    return Scenario(field, prev_phase + s, shifted, 2, d, s, horizon)

"""The torch correction head equals the JAX one it was read from."""

import flax.nnx as nnx
import jax.numpy as jnp
import numpy as np
import pytest

torch = pytest.importorskip("torch")

from rtc.models.correction import CorrectionConfig, CorrectionHead, corrector  # noqa: E402
from rtc.testing import perturb  # noqa: E402
from rtc.torch.correction import TorchCorrection  # noqa: E402


def test_the_torch_head_equals_the_jax_head():
    head = CorrectionHead(5, 3, 8, CorrectionConfig(32, 2), rngs=nnx.Rngs(0))
    nnx.update(head, perturb(nnx.state(head, nnx.Param), seed=1, scale=0.5))
    head.obs_mean.set_value(jnp.arange(5.0))
    head.obs_std.set_value(jnp.full(5, 2.0))
    rng = np.random.default_rng(0)
    obs, base = rng.normal(size=(64, 5)).astype(np.float32), rng.normal(size=(64, 3)).astype(np.float32)
    index, delay = rng.integers(0, 8, 64), rng.integers(0, 5, 64)
    want = np.asarray(head(jnp.asarray(obs), jnp.asarray(base), jnp.asarray(index), jnp.asarray(delay)))
    assert np.abs(want).max() > 0.1  # a head that does something
    got = TorchCorrection(head)(*(torch.as_tensor(x) for x in (obs, base, index, delay))).numpy()
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5 * max(1.0, np.abs(want).max()))
    # and the runtime's per-step correctors agree
    jax_step, torch_step = corrector(head), TorchCorrection(head).corrector()
    np.testing.assert_allclose(torch_step(obs[0], base[0], 3, 1), jax_step(obs[0], base[0], 3, 1), atol=1e-5)

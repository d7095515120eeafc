"""The batched guidance VJP of sample_rtc equals the paper's per-example vmap(vjp)."""

import flax.nnx as nnx
import jax
import numpy as np
import pytest

from rtc.jax import sample_rtc
from rtc.jax.reference import reference_sample_rtc
from rtc.models import FlowMixer, MixerConfig, as_velocity_fn, bind
from rtc.models.analytic import NonlinearField
from rtc.testing import chunk_atol, perturb

H, A, OBS, B = 8, 3, 4, 5


@pytest.mark.parametrize("d, s", [(1, 1), (2, 3), (4, 4)])
def test_batched_vjp_equals_per_example_vjp(d, s):
    keys = jax.random.split(jax.random.key(0), 3)
    obs, noise, prev = (
        jax.random.normal(k, shape) for k, shape in zip(keys, [(B, OBS), (B, H, A), (B, H, A)], strict=True)
    )
    apply, params = as_velocity_fn(FlowMixer(OBS, A, MixerConfig(32, 64, 16, 2, H), rngs=nnx.Rngs(0)))
    for field in (NonlinearField.random(0, H, A, OBS), bind(apply, perturb(params))):
        ours = sample_rtc(field, obs, noise, prev, d, s, 5)
        reference = reference_sample_rtc(field, obs, noise, prev, d, s, 5)
        np.testing.assert_allclose(ours, reference, rtol=0, atol=chunk_atol(reference, steps=5, per_step=2e-5))
        assert float(np.abs(ours - noise).max()) > 0.1  # it did sample something

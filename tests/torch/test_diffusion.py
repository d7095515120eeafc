"""rtc.torch.diffusion against rtc.jax.diffusion: the same network converted the same way."""

import numpy as np
import pytest
import torch

from rtc import jax as rj
from rtc import torch as rt
from rtc.diffusion import DiffusionSpec, NoiseSchedule
from rtc.jax.diffusion import velocity_field as jax_velocity_field
from rtc.models.analytic import NonlinearField
from rtc.testing import chunk_atol
from rtc.torch.analytic import TorchNonlinearField
from rtc.torch.diffusion import velocity_field as torch_velocity_field

H, A, OBS, B = 8, 3, 4, 6
SCHEDULE = NoiseSchedule.from_betas("squaredcos_cap_v2", 100)


@pytest.mark.parametrize("prediction", ["epsilon", "sample", "v_prediction"])
@pytest.mark.parametrize("timestep", ["continuous", "nearest"])
@pytest.mark.parametrize("clip_sample", [None, 1.0])
def test_torch_conversion_equals_jax(prediction, timestep, clip_sample):
    """A dense network (its timestep input scaled to [0, 1]) converted in both backends."""
    jf = NonlinearField.random(0, H, A, OBS)
    tf = TorchNonlinearField(jf)
    K = SCHEDULE.num_train_timesteps
    spec = DiffusionSpec(prediction, timestep, clip_sample)
    jv = jax_velocity_field(lambda obs, x, k: jf(obs, x, k.astype(np.float32) / K), SCHEDULE, spec)
    tv = torch_velocity_field(lambda obs, x, k: tf(obs, x, k.to(torch.float32) / K), SCHEDULE, spec)
    rng = np.random.default_rng(1)
    obs, x = rng.standard_normal((B, OBS)).astype(np.float32), rng.standard_normal((B, H, A)).astype(np.float32)
    tau = np.array([0.0, 0.05, 0.3, 0.61, 0.9, 1.0], np.float32)  # both ends lie outside the range
    out = tv(torch.tensor(obs), torch.tensor(x), torch.tensor(tau)).numpy()
    np.testing.assert_allclose(out, np.asarray(jv(obs, x, tau)), rtol=1e-4, atol=1e-4)
    noise, prev = rng.standard_normal((2, B, H, A)).astype(np.float32)
    t_chunk = rt.sample_rtc(tv, torch.tensor(obs), torch.tensor(noise), torch.tensor(prev), 2, 3, 5)
    j_chunk = rj.sample_rtc(jv, obs, noise, prev, 2, 3, 5)
    # The conversion divides by sigma and 1 - tau, which amplifies the backends' float32 rounding
    # along the guided chain (sample prediction reaches |x| ~ 50): a bound on the chunk's scale.
    j_chunk = np.asarray(j_chunk)
    atol = chunk_atol(j_chunk, steps=5, per_step=5e-5)
    np.testing.assert_allclose(t_chunk.detach().numpy(), j_chunk, rtol=0, atol=atol)


@pytest.mark.slow
def test_the_torch_diffusion_example_keeps_the_committed_prefix():
    """examples/torch_diffusion_policy.py: a diffusers-trained noise predictor served with RTC."""
    import importlib.util
    from pathlib import Path

    pytest.importorskip("diffusers", reason="the example trains with diffusers' DDPMScheduler")
    path = Path(__file__).resolve().parents[2] / "examples" / "torch_diffusion_policy.py"
    module_spec = importlib.util.spec_from_file_location("torch_diffusion_policy", path)
    example = importlib.util.module_from_spec(module_spec)
    module_spec.loader.exec_module(example)
    rates = example.main(steps=1500)
    assert 0.3 < rates["naive"] < 0.7  # bimodal: chance
    assert rates["rtc_identity"] < 0.1 and rates["rtc"] < 0.6 * rates["naive"]

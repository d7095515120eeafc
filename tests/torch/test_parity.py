"""rtc.torch against rtc.jax: same fields, same noise, chunks equal to 1e-5 (float32)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import torch

import rtc
from rtc import jax as rj
from rtc import torch as rt
from rtc.models.analytic import NonlinearField, obstacle_field
from rtc.testing import chunk_atol
from rtc.torch.analytic import TorchGaussianMixtureField, TorchNonlinearField

H, A, OBS, B = 8, 3, 4, 5


@pytest.fixture(scope="module")
def fields():
    jf = NonlinearField.random(0, H, A, OBS)
    weak = NonlinearField.random(1, H, A, OBS)
    rng = np.random.default_rng(0)
    obs = rng.standard_normal((B, OBS)).astype(np.float32)
    noise = rng.standard_normal((B, H, A)).astype(np.float32)
    prev = rng.standard_normal((B, H, A)).astype(np.float32)
    return jf, weak, TorchNonlinearField(jf), TorchNonlinearField(weak), obs, noise, prev


def _close(t_out, j_out, per_step=2e-6):
    """Equal to ``per_step`` x 5 steps of the chunk's scale (``rtc.testing.chunk_atol``): 1e-5 at unit scale."""
    j_out = np.asarray(j_out)
    np.testing.assert_allclose(
        t_out.detach().numpy(), j_out, rtol=0, atol=chunk_atol(j_out, steps=5, per_step=per_step)
    )


def test_flow(fields):
    jf, _, tf, _, obs, noise, _ = fields
    _close(rt.sample_flow(tf, torch.tensor(obs), torch.tensor(noise), 5), rj.sample_flow(jf, obs, noise, 5))


@pytest.mark.parametrize("schedule", rtc.SCHEDULES)
@pytest.mark.parametrize(("d", "s"), [(0, 1), (2, 3), (3, 5)])
def test_rtc_every_schedule(fields, schedule, d, s):
    jf, _, tf, _, obs, noise, prev = fields
    t_out = rt.sample_rtc(tf, torch.tensor(obs), torch.tensor(noise), torch.tensor(prev), d, s, 5, schedule, 5.0)
    _close(t_out, rj.sample_rtc(jf, obs, noise, prev, d, s, 5, schedule, 5.0))


def test_rtc_identity_jacobian(fields):
    jf, _, tf, _, obs, noise, prev = fields
    args = (2, 3, 5, "exp", 5.0, "identity")
    t_out = rt.sample_rtc(tf, torch.tensor(obs), torch.tensor(noise), torch.tensor(prev), *args)
    _close(t_out, rj.sample_rtc(jf, obs, noise, prev, *args))


def test_inpaint_and_training_time(fields):
    jf, _, tf, _, obs, noise, prev = fields
    o, n, p = torch.tensor(obs), torch.tensor(noise), torch.tensor(prev)
    _close(rt.sample_inpaint(tf, o, n, p, 2, 3, 5), rj.sample_inpaint(jf, obs, noise, prev, 2, 3, 5))
    _close(rt.sample_inpaint(tf, o, n, p, 2, 3, 5, "exp"), rj.sample_inpaint(jf, obs, noise, prev, 2, 3, 5, "exp"))
    tt = rt.sample_training_time(tf, o, n, p, 3, 5)
    _close(tt, rj.sample_training_time(jf, obs, noise, prev, 3, 5))
    np.testing.assert_array_equal(tt[:, :3].numpy(), prev[:, :3])


def test_bid_with_and_without_weak(fields):
    jf, jw, tf, tw, obs, _, prev = fields
    noise = np.random.default_rng(1).standard_normal((6, B, H, A)).astype(np.float32)
    o, n, p = torch.tensor(obs), torch.tensor(noise), torch.tensor(prev)
    _close(rt.sample_bid(tf, o, n, p, 2, 3, 5), rj.sample_bid(jf, obs, noise, prev, 2, 3, 5))
    _close(rt.sample_bid(tf, o, n, p, 2, 3, 5, 2, tw), rj.sample_bid(jf, obs, noise, prev, 2, 3, 5, 2, jw))


def test_analytic_mixture_field_parity(scenario):
    sc = scenario
    tf = TorchGaussianMixtureField(sc.field)
    noise = np.asarray(jax.random.normal(jax.random.key(3), sc.prev_chunk.shape))[:16]
    obs, prev = np.asarray(sc.obs)[:16], np.asarray(sc.prev_chunk)[:16]
    t_out = rt.sample_rtc(tf, obs, torch.tensor(noise), torch.tensor(prev), sc.d, sc.s, 5)
    _close(t_out, rj.sample_rtc(sc.field, jnp.asarray(obs), noise, prev, sc.d, sc.s, 5), per_step=2e-5)


def test_one_guided_step_against_torch_jacobian(fields):
    _, _, tf, _, obs, noise, prev = fields
    o, x, y = torch.tensor(obs), torch.tensor(noise), torch.tensor(prev)
    w = torch.as_tensor(rtc.prefix_weights(2, 3, H))
    tau = 0.3
    t = torch.full((B,), tau)
    jac = torch.autograd.functional.jacobian(lambda x_: x_ + (1 - tau) * tf(o, x_, t), x)  # [B,H,A,B,H,A]
    x1 = x + (1 - tau) * tf(o, x, t)
    err = (y - x1) * w[None, :, None]
    expected = tf(o, x, t) + float(rtc.guidance_weight(tau, 5.0)) * torch.einsum("bha,bhacij->cij", err, jac)
    got = rt.guided_velocity(tf, o, x, tau, y, w, 5.0)
    np.testing.assert_allclose(got.numpy(), expected.detach().numpy(), atol=1e-4)


def test_guidance_under_no_grad_and_inference_mode(fields):
    _, _, tf, _, obs, noise, prev = fields
    o, n, p = torch.tensor(obs), torch.tensor(noise), torch.tensor(prev)
    with torch.no_grad():
        a = rt.sample_rtc(tf, o, n, p, 2, 3, 5)
    _close(a, rt.sample_rtc(tf, o, n, p, 2, 3, 5))
    with torch.inference_mode(), pytest.raises(RuntimeError, match="inference_mode"):
        rt.sample_rtc(tf, o, n, p, 2, 3, 5)


def test_bfloat16(fields):
    _, _, tf, _, obs, noise, prev = fields
    out = rt.sample_rtc(tf, torch.tensor(obs), torch.tensor(noise).bfloat16(), torch.tensor(prev), 2, 3, 5)
    assert out.dtype == torch.bfloat16
    ref = rt.sample_rtc(tf, torch.tensor(obs), torch.tensor(noise), torch.tensor(prev), 2, 3, 5)
    assert float((out.float() - ref).abs().max()) < 0.2


def test_reversed_time_adapter_matches_native_convention(fields):
    """A pi0-style field (t = 1 noise, v' = noise - actions) wrapped by reversed_time samples the same."""
    _, _, tf, _, obs, noise, prev = fields

    def pi0_style(o, x, t_rev):  # the same field, written in the other convention
        return -tf(o, x, 1.0 - t_rev)

    o, n, p = torch.tensor(obs), torch.tensor(noise), torch.tensor(prev)
    _close(rt.sample_rtc(rt.reversed_time(pi0_style), o, n, p, 2, 3, 5), rt.sample_rtc(tf, o, n, p, 2, 3, 5))


def test_bad_arguments(fields):
    _, _, tf, _, obs, noise, prev = fields
    o, n, p = torch.tensor(obs), torch.tensor(noise), torch.tensor(prev)
    with pytest.raises(ValueError, match="max\\(1, d\\) <= s <= H - d"):
        rt.sample_rtc(tf, o, n, p, 3, 2, 5)
    with pytest.raises(ValueError, match="prev_chunk must have shape"):
        rt.sample_rtc(tf, o, n, p[:, :4], 2, 3, 5)
    with pytest.raises(ValueError, match="num_steps"):
        rt.sample_flow(tf, o, n, 0)


def test_torch_policy_in_the_runtime():
    from rtc.runtime import simulate

    field = TorchGaussianMixtureField(obstacle_field(16))
    policy = rt.TorchVelocityPolicy(field, 16, 2, method="rtc", obs_to_tensor=lambda ph: np.asarray([ph], np.float32))
    phase = [0.0]

    def step(_a):
        phase[0] += 1
        return np.float32(phase[0])

    run = simulate(policy, "rtc", np.float32(0.0), step, 20, 3, 4)
    assert run.actions.shape == (20, 2) and np.all(np.isfinite(run.actions))


def test_rtc_first_k_steps(fields):
    jf, _, tf, _, obs, noise, prev = fields
    t_out = rt.sample_rtc(tf, torch.tensor(obs), torch.tensor(noise), torch.tensor(prev), 2, 3, 5, guided_steps=2)
    _close(t_out, rj.sample_rtc(jf, obs, noise, prev, 2, 3, 5, guided_steps=2))

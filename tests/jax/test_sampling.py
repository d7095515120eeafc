"""Plain, guided and inpainting samplers of rtc.jax."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import rtc
from rtc.jax import guided_velocity, sample_flow, sample_inpaint, sample_rtc
from rtc.models.analytic import GaussianMixtureField, NonlinearField

H, A, OBS, B = 8, 3, 4, 5


@pytest.fixture(scope="module")
def nonlinear():
    field = NonlinearField.random(0, H, A, OBS)
    keys = jax.random.split(jax.random.key(0), 3)
    obs = jax.random.normal(keys[0], (B, OBS))
    noise = jax.random.normal(keys[1], (B, H, A))
    prev = jax.random.normal(keys[2], (B, H, A))
    return field, obs, noise, prev


def test_flow_matches_hand_euler(nonlinear):
    field, obs, noise, _ = nonlinear
    x = noise
    for i in range(4):
        x = x + 0.25 * field(obs, x, jnp.full((B,), i / 4))
    np.testing.assert_allclose(sample_flow(field, obs, noise, 4), x, atol=1e-5)


class _GridField:
    """A field that offers ``on_grid`` (rtc.jax.times) and records when it is asked."""

    def __init__(self, field):
        self.field, self.grids = field, []

    def __call__(self, obs, x, t):
        return self.field(obs, x, t)

    def on_grid(self, obs, taus):
        self.grids.append(np.asarray(taus))
        return lambda x, i: self.field(obs, x, jnp.broadcast_to(taus[i], (x.shape[0],)))


def test_samplers_condition_once_per_chunk_on_a_field_that_offers_the_grid(nonlinear):
    field, obs, noise, prev = nonlinear
    gridded = _GridField(field)
    for sample in (
        lambda f, n: sample_flow(f, obs, noise, n),
        lambda f, n: sample_rtc(f, obs, noise, prev, 2, 3, n),
        lambda f, n: sample_rtc(f, obs, noise, prev, 1, 2, n, jacobian="identity", guided_steps=2),
        lambda f, n: sample_inpaint(f, obs, noise, prev, 2, 3, n),
    ):
        gridded.grids.clear()
        np.testing.assert_allclose(sample(gridded, 5), sample(field, 5), atol=1e-6)
        assert len(gridded.grids) == 1  # once per chunk, for every step's time
        np.testing.assert_array_equal(gridded.grids[0], np.arange(5, dtype=np.float32) * np.float32(1 / 5))
    gridded.grids.clear()  # a traced number of steps has no static grid: the field is called per step
    traced = jax.jit(lambda n: sample_flow(gridded, obs, noise, n))(5)
    np.testing.assert_allclose(traced, sample_flow(field, obs, noise, 5), atol=1e-6)
    assert gridded.grids == []


def test_rtc_with_zero_guidance_is_plain_flow(nonlinear):
    field, obs, noise, prev = nonlinear
    guided = sample_rtc(field, obs, noise, prev, 2, 3, 5, max_guidance_weight=0.0)
    np.testing.assert_allclose(guided, sample_flow(field, obs, noise, 5), atol=1e-6)


def _reference_guided_velocity(field, obs, x, tau, target, weights, beta):
    """Eq. (2) written out with a full Jacobian (jax.jacobian), independent of the sampler's vjp."""
    t = jnp.full((x.shape[0],), tau)
    v = field(obs, x, t)
    x1_hat = x + (1 - tau) * v
    jac = jax.jacobian(lambda x_: x_ + (1 - tau) * field(obs, x_, t))(x)  # [B,H,A,B,H,A]
    err = (target - x1_hat) * weights[None, :, None]
    corr = jnp.einsum("bha,bhacij->cij", err, jac)
    return v + min(beta, float(rtc.guidance_weight(tau, beta))) * corr, v + float(rtc.guidance_weight(tau, beta)) * err


@pytest.mark.parametrize("tau", [0.0, 0.3, 0.8])
def test_guided_step_equals_full_jacobian_formula(nonlinear, tau):
    field, obs, noise, prev = nonlinear
    w = jnp.asarray(rtc.prefix_weights(2, 3, H))
    got = guided_velocity(field, obs, noise, jnp.float32(tau), prev, w, 5.0)
    expected, identity_shortcut = _reference_guided_velocity(field, obs, noise, tau, prev, w, 5.0)
    np.testing.assert_allclose(got, expected, atol=1e-4)
    # The test can tell: skipping the Jacobian (LeRobot-style) gives a clearly different field.
    assert float(jnp.max(jnp.abs(identity_shortcut - expected))) > 0.1
    # ... which is exactly what rtc_identity computes
    shortcut = guided_velocity(field, obs, noise, jnp.float32(tau), prev, w, 5.0, jacobian="identity")
    np.testing.assert_allclose(shortcut, identity_shortcut, atol=1e-5)


def test_identity_jacobian_is_exact_for_a_field_that_ignores_the_actions():
    """v = f(obs, t) only: dA1_hat/dA_tau is exactly I, so both guidances agree."""
    obs = jnp.arange(B, dtype=jnp.float32)[:, None]
    field = lambda o, x, t: jnp.broadcast_to(jnp.sin(o + t[:, None])[:, :, None], x.shape)  # noqa: E731
    noise, prev = jax.random.normal(jax.random.key(1), (2, B, H, A))
    for jacobian in ("vjp", "identity"):
        out = sample_rtc(field, obs, noise, prev, 2, 3, 5, jacobian=jacobian)
        if jacobian == "vjp":
            exact = out
    np.testing.assert_allclose(out, exact, atol=1e-5)
    with pytest.raises(ValueError, match="jacobian must be"):
        sample_rtc(field, obs, noise, prev, 2, 3, 5, jacobian="none")


def test_one_step_rtc_sampler_equals_formula(nonlinear):
    field, obs, noise, prev = nonlinear
    w = jnp.asarray(rtc.prefix_weights(1, 4, H, "linear"))
    expected, _ = _reference_guided_velocity(field, obs, noise, 0.0, prev, w, 2.0)
    got = sample_rtc(field, obs, noise, prev, 1, 4, 1, schedule="linear", max_guidance_weight=2.0)
    np.testing.assert_allclose(got, noise + expected, atol=1e-4)


def test_rtc_ignores_prev_chunk_beyond_overlap(nonlinear):
    field, obs, noise, prev = nonlinear
    poisoned = prev.at[:, H - 3 :].set(jnp.nan)
    a = sample_rtc(field, obs, noise, prev, 2, 3, 5)
    b = sample_rtc(field, obs, noise, poisoned, 2, 3, 5)
    assert bool(jnp.all(jnp.isfinite(b)))
    np.testing.assert_allclose(a, b, atol=1e-6)


def test_traced_arguments_equal_static(nonlinear):
    field, obs, noise, prev = nonlinear
    static = sample_rtc(field, obs, noise, prev, 2, 3, 5)

    @jax.jit
    def traced(d, s, n, beta):
        return sample_rtc(field, obs, noise, prev, d, s, n, max_guidance_weight=beta)

    np.testing.assert_allclose(traced(jnp.int32(2), jnp.int32(3), jnp.int32(5), 5.0), static, atol=1e-5)
    # One compilation serves every delay: a different d gives a different (valid) result.
    other = traced(jnp.int32(1), jnp.int32(3), jnp.int32(5), 5.0)
    np.testing.assert_allclose(other, sample_rtc(field, obs, noise, prev, 1, 3, 5), atol=1e-5)
    assert traced._cache_size() == 1


def test_jit_with_static_ints(nonlinear):
    field, obs, noise, prev = nonlinear
    fn = jax.jit(functools.partial(sample_rtc, field), static_argnames=("inference_delay", "execution_horizon"))
    got = fn(obs, noise, prev, inference_delay=2, execution_horizon=3, num_steps=5)
    np.testing.assert_allclose(got, sample_rtc(field, obs, noise, prev, 2, 3, 5), atol=1e-5)


def test_bfloat16_runs(nonlinear):
    field, obs, noise, prev = nonlinear
    out = sample_rtc(field, obs, noise.astype(jnp.bfloat16), prev, 2, 3, 5)
    assert out.dtype == jnp.bfloat16
    np.testing.assert_allclose(out.astype(jnp.float32), sample_rtc(field, obs, noise, prev, 2, 3, 5), atol=0.15)


def _frozen_error(chunks, prev, d):
    return float(jnp.mean(jnp.linalg.norm(chunks[:, :d] - prev[:, :d], axis=-1)))


def test_rtc_freezes_prefix_and_keeps_mode(scenario):
    sc = scenario
    noise = jax.random.normal(jax.random.key(7), sc.prev_chunk.shape)
    plain = sample_flow(sc.field, sc.obs, noise, 5)
    guided = sample_rtc(sc.field, sc.obs, noise, sc.prev_chunk, sc.d, sc.s, 5)
    err_plain, err_rtc = _frozen_error(plain, sc.prev_chunk, sc.d), _frozen_error(guided, sc.prev_chunk, sc.d)
    assert err_rtc < 0.25 * err_plain, (err_rtc, err_plain)
    modes_plain, modes_rtc = sc.field.mode_of(sc.obs, plain), sc.field.mode_of(sc.obs, guided)
    side = sc.field.means_fn.side
    # Unguided: chance (6 equally likely modes, 2 sides).
    assert float(jnp.mean(modes_plain == sc.prev_mode)) < 0.3
    assert 0.35 < float(jnp.mean(side(modes_plain) == side(sc.prev_mode))) < 0.65
    assert float(jnp.mean(modes_rtc == sc.prev_mode)) > 0.95


def test_soft_mask_beats_hard_mask_on_later_overlap(scenario):
    """Paper Fig. 4: hard masking matches the first d actions, but not the rest of the overlap."""
    sc = scenario
    noise = jax.random.normal(jax.random.key(8), sc.prev_chunk.shape)
    soft = sample_rtc(sc.field, sc.obs, noise, sc.prev_chunk, sc.d, sc.s, 5, schedule="exp")
    hard = sample_rtc(sc.field, sc.obs, noise, sc.prev_chunk, sc.d, sc.s, 5, schedule="hard")
    plain = sample_flow(sc.field, sc.obs, noise, 5)
    assert _frozen_error(hard, sc.prev_chunk, sc.d) < 0.5 * _frozen_error(plain, sc.prev_chunk, sc.d)
    later = slice(sc.d, sc.horizon - sc.s)

    def later_err(x):
        return float(jnp.mean(jnp.linalg.norm(x[:, later] - sc.prev_chunk[:, later], axis=-1)))

    assert later_err(soft) < 0.7 * later_err(hard), (later_err(soft), later_err(hard))


@pytest.mark.slow
def test_flow_sampling_reaches_the_analytic_target():
    """The analytic field is right: many Euler steps land on the mixture's modes, in proportion."""
    means = jnp.stack([jnp.ones((H, A)), -jnp.ones((H, A))])
    field = GaussianMixtureField(lambda obs: jnp.broadcast_to(means, (obs.shape[0], 2, H, A)), (0.1, 0.1), (0.3, 0.7))
    obs = jnp.zeros((2000,))
    x = sample_flow(field, obs, jax.random.normal(jax.random.key(3), (2000, H, A)), 100)
    modes = field.mode_of(obs, x)
    assert abs(float(jnp.mean(modes == 0)) - 0.3) < 0.05
    resid = x - means[modes]
    assert abs(float(jnp.std(resid)) - 0.1) < 0.02


def test_inpaint_overwrites_prefix(scenario):
    sc = scenario
    noise = jax.random.normal(jax.random.key(9), sc.prev_chunk.shape)
    out = sample_inpaint(sc.field, sc.obs, noise, sc.prev_chunk, sc.d, sc.s, 5)
    np.testing.assert_allclose(out[:, : sc.d], sc.prev_chunk[:, : sc.d], atol=1e-6)
    # d = 0 with the hard schedule constrains nothing: plain flow sampling.
    np.testing.assert_allclose(
        sample_inpaint(sc.field, sc.obs, noise, sc.prev_chunk, 0, sc.s, 5),
        sample_flow(sc.field, sc.obs, noise, 5),
        atol=1e-6,
    )


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"inference_delay": 3, "execution_horizon": 2}, "max\\(1, d\\) <= s <= H - d"),
        ({"inference_delay": 2, "execution_horizon": 7}, "max\\(1, d\\) <= s <= H - d"),
        ({"num_steps": 0}, "num_steps must be >= 1"),
        ({"max_guidance_weight": -1.0}, "max_guidance_weight"),
        ({"schedule": "cos"}, "schedule must be one of"),
    ],
)
def test_rtc_rejects_bad_arguments(nonlinear, kwargs, match):
    field, obs, noise, prev = nonlinear
    args = {"inference_delay": 2, "execution_horizon": 3, "num_steps": 5} | kwargs
    with pytest.raises(ValueError, match=match):
        sample_rtc(field, obs, noise, prev, **args)


def test_shape_mismatches_are_named(nonlinear):
    field, obs, noise, prev = nonlinear
    with pytest.raises(ValueError, match="prev_chunk must have shape"):
        sample_rtc(field, obs, noise, prev[:, :-1], 2, 3, 5)
    with pytest.raises(ValueError, match="noise must be 3-D"):
        sample_flow(field, obs, noise[0], 5)
    with pytest.raises(ValueError, match="velocity_fn must return"):
        sample_flow(lambda o, x, t: x[:, :-1], obs, noise, 5)
    with pytest.raises(ValueError, match="prev_chunk must have shape"):
        sample_inpaint(field, obs, noise, prev[:1], 2, 3, 5)


def test_guiding_the_first_k_steps_then_plain_euler(nonlinear):
    """guided_steps=k: k guided Euler steps, then plain ones, written out by hand; k >= n is RTC,
    k = 0 plain flow; the same in torch."""
    field, obs, noise, prev = nonlinear
    n, k = 5, 2
    weights = rtc.prefix_weights(2, 3, H, "exp", xp=jnp)
    x, dt = noise, 1.0 / n
    for i in range(n):
        tau = i / n
        if i < k:
            x = x + dt * guided_velocity(field, obs, x, jnp.float32(tau), prev, weights, 5.0)
        else:
            x = x + dt * field(obs, x, jnp.full((B,), tau, jnp.float32))
    np.testing.assert_allclose(sample_rtc(field, obs, noise, prev, 2, 3, n, guided_steps=k), x, atol=1e-5)
    np.testing.assert_allclose(
        sample_rtc(field, obs, noise, prev, 2, 3, n, guided_steps=9),
        sample_rtc(field, obs, noise, prev, 2, 3, n),
        atol=1e-6,
    )
    np.testing.assert_allclose(
        sample_rtc(field, obs, noise, prev, 2, 3, n, guided_steps=0), sample_flow(field, obs, noise, n), atol=1e-6
    )
    with pytest.raises(ValueError, match="guided_steps must be >= 0"):
        sample_rtc(field, obs, noise, prev, 2, 3, n, guided_steps=-1)

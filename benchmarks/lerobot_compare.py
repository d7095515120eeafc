"""Our torch RTC against LeRobot's ``RTCProcessor``: one guided step, chunk quality, latency.

Run (LeRobot is not a dependency; its wheel is pure Python, install it without its dependencies so
it cannot replace the pinned torch, or unpack it anywhere and pass ``--lerobot-path``)::

    .venv/bin/pip install --no-deps lerobot==0.4.4
    .venv/bin/python benchmarks/lerobot_compare.py

Only ``lerobot.policies.rtc`` is loaded (the package ``lerobot.policies`` is stubbed so that the
policy zoo and its dependencies are not imported); LeRobot's code runs unmodified. Mapping of the
conventions: LeRobot's time runs 1 (noise) -> 0, its velocity is ``-v_ours``, and its
``execution_horizon`` argument is where the mask reaches zero, i.e. the paper's ``H - s``.

1. One guided step on the same network, inputs and time: ours (VJP through the network), LeRobot's,
   and ours with the network's Jacobian replaced by the identity.
2. Chunk quality on the analytic obstacle policy (the ``rtc demo`` setting: H = 16, d = 3, s = 5,
   512 trials, same noise): error to the frozen prefix and how often the previous way round is kept.
3. Per-chunk latency on the transformer action expert of ``torch_latency.py`` (H = 50, A = 14, n = 5).
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import sys
import types
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import torch

from rtc.demo import DemoConfig, chunk_metrics, previous_chunk
from rtc.masks import guidance_weight, prefix_weights
from rtc.models.analytic import NonlinearField, obstacle_field
from rtc.torch import sample_flow, sample_rtc
from rtc.torch.analytic import TorchGaussianMixtureField, TorchNonlinearField
from rtc.torch.sampling import guided_velocity

sys.path.insert(0, str(Path(__file__).parent))
from torch_latency import ActionExpert, timed


def load_lerobot(path: str | None) -> tuple[type, type, type]:
    if path:
        sys.path.insert(0, path)
    spec = importlib.util.find_spec("lerobot")
    if spec is None or spec.submodule_search_locations is None:
        raise SystemExit(
            "lerobot is not importable: `.venv/bin/pip install --no-deps lerobot==0.4.4` or pass --lerobot-path"
        )
    stub = types.ModuleType("lerobot.policies")  # skip lerobot/policies/__init__.py (the policy zoo)
    stub.__path__ = [str(Path(next(iter(spec.submodule_search_locations))) / "policies")]
    sys.modules["lerobot.policies"] = stub
    modeling = importlib.import_module("lerobot.policies.rtc.modeling_rtc")
    config = importlib.import_module("lerobot.policies.rtc.configuration_rtc")
    schedule = importlib.import_module("lerobot.configs.types").RTCAttentionSchedule
    return modeling.RTCProcessor, config.RTCConfig, schedule


class LeRobotGuidance:
    """LeRobot's ``RTCProcessor.denoise_step`` seen as our guided velocity ``v(x, tau)``."""

    def __init__(self, processor_cls: type, config_cls: type, schedule: type, beta: float) -> None:
        self.proc = processor_cls(
            config_cls(enabled=True, prefix_attention_schedule=schedule.EXP, max_guidance_weight=beta)
        )

    def velocity(self, field, obs, x: torch.Tensor, tau: float, prev: torch.Tensor, d: int, s: int) -> torch.Tensor:
        h = x.shape[1]
        t = torch.full((x.shape[0],), tau)
        v_theirs = self.proc.denoise_step(
            x, prev[:, : h - s], d, 1.0 - tau, lambda x_t: -field(obs, x_t, t), execution_horizon=h - s
        )
        return -v_theirs

    def sample(self, field, obs, noise, prev, d, s, num_steps) -> torch.Tensor:
        x = noise
        for i in range(num_steps):
            x = x + self.velocity(field, obs, x, i / num_steps, prev, d, s).detach() / num_steps
        return x


def identity_jacobian_velocity(field, obs, x, tau, prev, w, beta) -> torch.Tensor:
    """Eq. (2) with dA1_hat/dA_tau replaced by I: the correction is just the weighted error."""
    v = field(obs, x, torch.full((x.shape[0],), tau))
    x1 = x + (1 - tau) * v
    return v + float(guidance_weight(tau, beta, xp=np)) * (prev - x1) * w[None, :, None]


def one_step(lerobot: LeRobotGuidance, beta: float) -> None:
    torch.manual_seed(0)
    h, a, o, d, s, tau = 50, 14, 8, 6, 25, 0.4
    fields = {
        "nonlinear field": TorchNonlinearField(NonlinearField.random(0, h, a, o, hidden=64)),
        "transformer expert": ActionExpert(h, a, o, 128, 2).eval(),
    }
    x, prev, obs = torch.randn(1, h, a), torch.randn(1, h, a), torch.randn(1, o)
    w = torch.as_tensor(prefix_weights(d, s, h, "exp", xp=np), dtype=torch.float32)
    print(f"1. one guided step (H={h}, A={a}, d={d}, s={s}, tau={tau}, beta={beta}): max |difference|")
    print(f"{'field':<20} {'LeRobot - ours':>15} {'LeRobot - ours(J=I)':>20} {'|ours - v|':>11}")
    for name, f in fields.items():
        with torch.no_grad():
            t = torch.full((1,), tau)
            ours = guided_velocity(f, obs, x, tau, prev, w, beta)
            theirs = lerobot.velocity(f, obs, x, tau, prev, d, s)
            ident = identity_jacobian_velocity(f, obs, x, tau, prev, w, beta)
            plain = f(obs, x, t)
        print(
            f"{name:<20} {(theirs - ours).abs().max():>15.4f} {(theirs - ident).abs().max():>20.2e} "
            f"{(ours - plain).abs().max():>11.4f}"
        )


def chunk_quality(lerobot: LeRobotGuidance, beta: float) -> None:
    cfg = DemoConfig()
    field = obstacle_field(cfg.horizon)
    tfield = TorchGaussianMixtureField(field)
    import jax

    k_prev, k_noise = jax.random.split(jax.random.key(cfg.seed))
    prev_j, obs_j = previous_chunk(field, cfg, k_prev)
    noise = torch.as_tensor(np.array(jax.random.normal(k_noise, prev_j.shape)))
    prev = torch.as_tensor(np.nan_to_num(np.asarray(prev_j)))
    obs = np.asarray(obs_j)
    d, s, n = cfg.inference_delay, cfg.execution_horizon, cfg.num_steps
    with torch.no_grad():
        chunks = {
            "naive": sample_flow(tfield, obs, noise, n),
            "ours (rtc)": sample_rtc(tfield, obs, noise, prev, d, s, n, max_guidance_weight=beta),
            "LeRobot RTC": lerobot.sample(tfield, obs, noise, prev, d, s, n),
        }
    print(
        f"\n2. chunk quality, analytic obstacle policy (H={cfg.horizon}, d={d}, s={s}, n={n}, beta={beta}, "
        f"{cfg.batch} trials, same noise)"
    )
    cols = ("frozen_err", "overlap_err", "same_mode")
    print(f"{'method':<14}" + "".join(f"{c:>13}" for c in cols))
    for name, c in chunks.items():
        m = chunk_metrics(field, jnp.asarray(obs), c.numpy(), np.asarray(prev_j), cfg)
        print(f"{name:<14}" + "".join(f"{m[c]:>13.3f}" for c in cols))


def latency(lerobot: LeRobotGuidance, beta: float, width: int, layers: int, repeats: int) -> None:
    torch.manual_seed(0)
    h, a, o, d, s, n = 50, 14, 32, 6, 25, 5
    model = ActionExpert(h, a, o, width, layers).eval()
    obs, noise, prev = torch.randn(1, o), torch.randn(1, h, a), torch.randn(1, h, a)
    with torch.no_grad():
        rows = {
            "sample_flow": timed(lambda: sample_flow(model, obs, noise, n), repeats),
            "ours (rtc)": timed(
                lambda: sample_rtc(model, obs, noise, prev, d, s, n, max_guidance_weight=beta), repeats
            ),
            "LeRobot RTC": timed(lambda: lerobot.sample(model, obs, noise, prev, d, s, n), repeats),
        }
    params = sum(p.numel() for p in model.parameters()) / 1e6
    print(
        f"\n3. per-chunk latency, transformer expert {params:.1f}M params, H={h}, A={a}, n={n}, "
        f"torch {torch.__version__}, {torch.get_num_threads()} threads"
    )
    print(f"{'sampler':<14} {'ms/chunk':>9} {'vs flow':>8}")
    for name, t in rows.items():
        print(f"{name:<14} {t:>9.1f} {t / rows['sample_flow']:>7.2f}x")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--lerobot-path", default=None, help="a folder holding the lerobot package")
    parser.add_argument("--beta", type=float, default=5.0, help="max guidance weight for both")
    parser.add_argument("--width", type=int, default=512)
    parser.add_argument("--layers", type=int, default=6)
    parser.add_argument("--repeats", type=int, default=10)
    args = parser.parse_args()
    lerobot = LeRobotGuidance(*load_lerobot(args.lerobot_path), beta=args.beta)
    version = importlib.import_module("lerobot").__version__
    print(f"LeRobot {version} (lerobot.policies.rtc.modeling_rtc.RTCProcessor, unmodified)\n")
    one_step(lerobot, args.beta)
    chunk_quality(lerobot, args.beta)
    latency(lerobot, args.beta, args.width, args.layers, args.repeats)


if __name__ == "__main__":
    main()

"""The method registry: one entry per method, and every consumer reads it."""

import pytest

from rtc.methods import GUIDED_METHODS, METHODS, POLICY_METHODS, REGISTRY, get_method, servable


def test_the_registry_holds_the_papers_methods_and_ablations():
    paper = {
        "synchronous",
        "naive",
        "te_sparse",
        "te_dense",
        "rtc",
        "hard",
        "linear",
        "inpaint",
        "bid",
        "training_time",
    }
    assert paper | {"ones", "bid_weak"} <= set(METHODS)
    assert set(GUIDED_METHODS) >= {"rtc", "hard", "linear", "ones", "inpaint", "bid", "bid_weak", "training_time"}
    assert not {"naive", "te_sparse", "te_dense", "synchronous"} & set(GUIDED_METHODS)
    assert REGISTRY["rtc"].schedule == "exp" and REGISTRY["hard"].schedule == "hard"
    assert REGISTRY["inpaint"].schedule == "hard"  # Diffuser's exact overwrite


def test_execution_only_methods_run_on_a_naive_policy():
    for m in ("te_sparse", "te_dense", "synchronous", "naive"):
        assert REGISTRY[m].policy_method == "naive"
    for m in GUIDED_METHODS:
        assert REGISTRY[m].policy_method == (REGISTRY[m].corrects or m)
    assert set(POLICY_METHODS) == {"naive", *(m for m in GUIDED_METHODS if not get_method(m).corrected)}


def test_servable_methods_need_what_the_model_has():
    assert "training_time" not in servable() and "bid_weak" not in servable()
    assert "training_time" in servable("training_time") and "vlash" not in servable("training_time")
    assert "vlash" in servable("vlash") and "training_time" not in servable("vlash")
    assert "bid_weak" in servable(weak_policy=True)
    assert {"naive", "rtc", "bid"} <= set(servable())


def test_unknown_method_names_the_parameter_and_the_choices():
    with pytest.raises(ValueError, match=r"method must be one of \(.*'rtc'.*\), got 'rtcc'"):
        get_method("rtcc")
    with pytest.raises(ValueError, match="policy method must be one of"):
        get_method("te_sparse", param="policy method", among=POLICY_METHODS)


def test_rtc_identity_runs_in_the_runtime_the_server_and_the_wall_clock():
    """The method added through one registry entry reaches every consumer (the engine: its
    step-for-step test in tests/bench/test_engine.py runs every registered method)."""
    import numpy as np

    from rtc.models.analytic import obstacle_field
    from rtc.runtime import VelocityPolicy, make_strategy
    from rtc.serving import RemotePolicy
    from rtc.serving.policies import build_factory
    from rtc.serving.server import ServerConfig
    from rtc.wallclock import WallClockConfig

    assert make_strategy("rtc_identity").uses_prev_chunk
    policy = VelocityPolicy(obstacle_field(16), 16, 2, method="rtc_identity")
    prev = np.zeros((16, 2), np.float32)
    assert np.isfinite(policy.infer(np.float32(1.0), prev, 2, 4)).all()
    served = build_factory("obstacle")
    assert "rtc_identity" in served.methods
    server = served.server(ServerConfig(port=0)).start()
    try:
        remote = RemotePolicy(f"ws://127.0.0.1:{server.port}", method="rtc_identity")
        assert remote.infer(np.float32(1.0), prev, 2, 4).shape == (16, 2)
        remote.close()
    finally:
        server.stop()
    assert WallClockConfig(methods=("rtc_identity",)).methods == ("rtc_identity",)


def test_the_methods_defaults_are_written_once():
    """beta, the TE decay and BID's sample count are defined in rtc.methods and read from there:
    no other module writes these values out for these parameters (a copy would drift). Presets
    that choose other sizes (BID with 8 samples on a CPU) are choices, not copies."""
    import re
    from pathlib import Path

    import rtc
    from rtc.methods import BID_SAMPLES, ENSEMBLE_DECAY, GUIDANCE_LIMIT

    assert (GUIDANCE_LIMIT, ENSEMBLE_DECAY, BID_SAMPLES) == (5.0, 0.01, 32)  # the paper's values
    literal = re.compile(
        r"\b(max_guidance_weight|bid_samples|ensemble_decay|decay|beta|beta_a)\s*(:\s*[\w\[\], |]+)?=\s*(5\.0|0\.01|32)\b"
    )
    package = Path(rtc.__file__).parent
    found = [
        f"{path.relative_to(package)}:{n}: {line.strip()}"
        for path in package.rglob("*.py")
        if path.name != "methods.py"
        for n, line in enumerate(path.read_text().splitlines(), 1)
        if literal.search(line)
    ]
    assert not found, found


def test_the_follow_up_methods_are_the_later_papers_ones():
    later = {m for m in METHODS if get_method(m).follow_up}
    assert {"a2c2", "rtc_a2c2", "training_time", "vlash"} <= later
    assert not later & {"naive", "rtc", "rtc_identity", "hard", "bid", "bid_weak", "te_sparse", "synchronous"}


def test_a_corrected_method_runs_its_base_methods_chunks():
    for name, base in (("a2c2", "naive"), ("rtc_a2c2", "rtc")):
        spec, plain = get_method(name), get_method(base)
        assert spec.corrected and not plain.corrected and spec.corrects == base
        assert (spec.sampler, spec.schedule, spec.jacobian, spec.execution) == (
            plain.sampler,
            plain.schedule,
            plain.jacobian,
            plain.execution,
        )
        assert spec.policy_method == plain.policy_method and name not in POLICY_METHODS


def test_both_backends_read_one_table_of_samplers_by_kind():
    from rtc.jax.methods import SAMPLERS as JAX_SAMPLERS
    from rtc.methods import SAMPLER_FUNCTIONS, sampler_table
    from rtc.torch.sampling import SAMPLERS as TORCH_SAMPLERS

    for table, module in ((JAX_SAMPLERS, "rtc.jax"), (TORCH_SAMPLERS, "rtc.torch")):
        assert list(table) == list(SAMPLER_FUNCTIONS)
        assert all(f.__name__ == SAMPLER_FUNCTIONS[k] and f.__module__.startswith(module) for k, f in table.items())
    swapped = [JAX_SAMPLERS[k] for k in SAMPLER_FUNCTIONS]
    swapped[0], swapped[1] = swapped[1], swapped[0]
    with pytest.raises(ValueError, match="in this order"):
        sampler_table(*swapped)

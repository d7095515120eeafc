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
        assert REGISTRY[m].policy_method == m
    assert set(POLICY_METHODS) == {"naive", *GUIDED_METHODS}


def test_servable_methods_need_what_the_model_has():
    assert "training_time" not in servable() and "bid_weak" not in servable()
    assert "training_time" in servable(training_time=True)
    assert "bid_weak" in servable(weak_policy=True)
    assert {"naive", "rtc", "bid"} <= set(servable())


def test_unknown_method_names_the_parameter_and_the_choices():
    with pytest.raises(ValueError, match=r"method must be one of \(.*'rtc'.*\), got 'rtcc'"):
        get_method("rtcc")
    with pytest.raises(ValueError, match="policy method must be one of"):
        get_method("te_sparse", param="policy method", among=POLICY_METHODS)

"""Figure conventions of rtc.bench.report."""

from rtc.bench.report import COLORS
from rtc.methods import REGISTRY


def test_every_method_has_its_own_colour():
    assert set(REGISTRY) <= set(COLORS), f"no colour for {sorted(set(REGISTRY) - set(COLORS))}"
    assert len(set(COLORS.values())) == len(COLORS)

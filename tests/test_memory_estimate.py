"""The memory estimate that guards `simulate` is an upper bound of what the engine allocates
(numpy reports its buffers to tracemalloc), and a mission beyond the machine is refused with
both numbers before anything is allocated."""

from __future__ import annotations

import tracemalloc

import pytest

from mavswarm.core.schemes import SchemeConfig
from mavswarm.memory import available_bytes, human, sim_bytes, too_big
from mavswarm.mission import AgentsSpec, Mission, MissionError
from mavswarm.montecarlo import simulate

pytestmark = pytest.mark.timeout(300)

CASES = [("dt", 50, 400, 20, 1), ("bs", 50, 400, 20, 1), ("bs", 200, 20, 5, 40),
         ("bs", 300, 10, 5, None), ("d2d", 50, 400, 20, 1), ("d2d", 400, 40, 5, 1),
         ("dt", 3000, 10, 5, 1), ("dt", 20, 5, 5000, 1)]


@pytest.mark.parametrize("kind,agents,runs,rounds,k", CASES)
def test_estimate_bounds_the_measured_peak(kind, agents, runs, rounds, k):
    m = Mission(rounds=rounds, runs=runs, agents=AgentsSpec(agents),
                scheme=SchemeConfig(kind=kind, k=k))
    tracemalloc.start()
    try:
        res = simulate(m)
        _ = res.cum_tx  # what write_sim computes next
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    est = sim_bytes(agents, runs, rounds, kind, k)
    assert peak <= est, f"measured {human(peak)} > estimate {human(est)}"


def test_too_big_names_estimate_and_machine():
    assert too_big(50, 100, 300) is None
    why = too_big(10**6, 10**5, 10)
    assert why is not None and "need about" in why and "this machine has" in why
    assert available_bytes() > 0
    with pytest.raises(MissionError, match=r"agents\.count, runs, rounds: .* need about .*"
                                           r"this machine has .* available"):
        Mission(agents=AgentsSpec(10**6), runs=10**5, rounds=10)

"""Cold JIT compile cost of every kernel family the offline engine and the live round use.

    NUMBA_CACHE_DIR=$(mktemp -d) python bench/bench_compile.py

Run it with an empty cache directory (everything compiles); CPU seconds are the comparable
figure on a shared machine. A kernel compiled by an earlier line is not compiled again.
"""

from __future__ import annotations

import time


def main() -> None:
    """Simulate a few rounds of each kernel family, printing CPU and wall time of each."""
    t0, c0 = time.perf_counter(), time.process_time()
    from mavswarm.core.schemes import SchemeConfig
    from mavswarm.mission import AgentsSpec, Mission
    from mavswarm.montecarlo import simulate

    def m(kind: str, n: int = 50, **kw) -> Mission:
        return Mission(rounds=3, agents=AgentsSpec(n), scheme=SchemeConfig(kind, **kw))

    for label, mission, runs, kw in (
            ("dt offline (compiled loop, serial)", m("dt"), 2, {}),
            ("dt per-round (swarm_round, the live path)", m("dt"), 1, {"per_round": True}),
            ("bs offline", m("bs", k=1), 2, {}),
            ("bs per-round", m("bs", k=1), 1, {"per_round": True}),
            ("d2d offline", m("d2d", 300, radius_m=50.0), 2, {}),
            ("d2d per-round", m("d2d", 300, radius_m=50.0), 1, {"per_round": True}),
            ("compiled loop, parallel variant", m("dt", 5000), 40, {})):
        c, w = time.process_time(), time.perf_counter()
        simulate(mission, runs=runs, seed=0, **kw)
        print(f"{label:45s} cpu {time.process_time() - c:6.1f} s  "
              f"wall {time.perf_counter() - w:6.1f} s", flush=True)
    print(f"total cpu {time.process_time() - c0:.1f} s wall {time.perf_counter() - t0:.1f} s")


if __name__ == "__main__":
    main()

"""What the input guards cost and how tight they are, as ratios measured in this run.

1. Refusing a hostile mission file (tests/test_hostile_missions.py's table) against loading
   the shipped missions/spill_search.yaml: time ratio, and message length.
2. The memory estimate that guards `simulate` against the engine's measured peak
   (tracemalloc; numpy reports its buffers to it): estimate / measured, >= 1 by design.

    python bench/bench_input_guards.py            # about a minute
"""

from __future__ import annotations

import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from mavswarm.core.schemes import SchemeConfig  # noqa: E402
from mavswarm.memory import human, sim_bytes  # noqa: E402
from mavswarm.mission import AgentsSpec, Mission, MissionError, load_mission  # noqa: E402
from mavswarm.montecarlo import simulate  # noqa: E402
from tests.test_hostile_missions import TABLE  # noqa: E402


def _best_of(fn, n: int = 5) -> float:
    best = float("inf")
    for _ in range(n):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def loader() -> None:
    load_mission(ROOT / "missions" / "spill_search.yaml")  # warm the lazy imports
    base = _best_of(lambda: load_mission(ROOT / "missions" / "spill_search.yaml"))
    print(f"baseline: load missions/spill_search.yaml {base * 1e3:.2f} ms")
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bad.yaml"
        for name, (text, _) in TABLE.items():
            path.write_bytes(text if isinstance(text, bytes) else text.encode())

            def refuse() -> None:
                try:
                    load_mission(path)
                except MissionError as exc:
                    refuse.msg = str(exc)  # type: ignore[attr-defined]

            rows.append((_best_of(refuse, 3), name, len(refuse.msg)))  # type: ignore[attr-defined]
    rows.sort(reverse=True)
    print("| hostile file (slowest 6) | refuse (ms) | ratio to baseline | message chars |")
    print("|---|---|---|---|")
    for dt, name, n in rows[:6]:
        print(f"| {name} | {dt * 1e3:.1f} | {dt / base:.1f} | {n} |")
    print(f"all {len(rows)} refused; longest message {max(r[2] for r in rows)} characters")


CASES = [("dt", 50, 4000, 10, 1), ("bs", 50, 4000, 10, 1), ("d2d", 50, 4000, 10, 1),
         ("d2d", 400, 400, 5, 1), ("bs", 1000, 20, 5, 100), ("dt", 20000, 5, 5, 1)]


def memory() -> None:
    print("| scheme, agents x runs x rounds | measured peak | estimate | estimate / measured |")
    print("|---|---|---|---|")
    for kind, n, r, t, k in CASES:
        m = Mission(rounds=t, runs=r, agents=AgentsSpec(n), scheme=SchemeConfig(kind=kind, k=k))
        tracemalloc.start()
        try:
            _ = simulate(m).cum_tx
            peak = tracemalloc.get_traced_memory()[1]
        finally:
            tracemalloc.stop()
        est = sim_bytes(n, r, t, kind, k)
        label = f"{kind}{f' K={k}' if kind == 'bs' else ''}, {n} x {r} x {t}"
        print(f"| {label} | {human(peak)} | {human(est)} | {est / peak:.2f} |")


if __name__ == "__main__":
    loader()
    memory()

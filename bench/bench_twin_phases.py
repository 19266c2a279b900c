"""Where a live lockstep round's wall time goes, seen from the twin server (a profiling aid
beside bench_twin.py, not a benchmark: it prints no ratio).

    python bench/bench_twin_phases.py [VEHICLES] [ROUNDS]      # default 50 150

The bench mission (bench_twin.bench_mission: lockstep, 2 Hz telemetry) is flown once with
RoundLoop / FleetRound methods wrapped by timers. Per round (rounds 2..T): the core's
swarm_round and the loop between rounds, opening the round and sending the setpoints (and
ADVANCE), waiting for the first report (the emulator reads the setpoints and jumps), the
first report to the last (receiving), and the records; then the CPU time per round of the
server and of the emulator process (less sensitive to a loaded machine than wall time).
"""

from __future__ import annotations

import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import bench_twin  # noqa: E402

from mavswarm.twin import server  # noqa: E402
from mavswarm.twin.fleet_round import FleetRound  # noqa: E402
from mavswarm.twin.rounds import RoundLoop  # noqa: E402

PHASES = ("core + loop", "begin + send", "wait first report", "first -> last report",
          "record")


def children_cpu_s() -> float:
    """CPU seconds (user + system) used so far by this process's live children (the
    emulator), from /proc (0 where there is no /proc)."""
    total = 0
    try:
        tasks = os.listdir("/proc/self/task")
    except OSError:
        return 0.0
    for tid in tasks:
        try:
            kids = Path(f"/proc/self/task/{tid}/children").read_text().split()
        except OSError:
            continue
        for pid in kids:
            try:
                fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            total += int(fields[11]) + int(fields[12])  # utime, stime (clock ticks)
    return total / os.sysconf("SC_CLK_TCK")


cpu: list[tuple[float, float]] = []  # (server, emulator) CPU seconds after each record


def timed_run(count: int, rounds: int) -> list[tuple[float, ...]]:
    """Fly the bench mission once; per round, the seconds spent in each of PHASES."""
    rec: list[tuple[float, ...]] = []
    cur: dict[str, float | None] = {}
    begin, collect, record, handle = (RoundLoop._begin, RoundLoop._collect, RoundLoop._record,
                                      FleetRound.handle)

    async def begin_t(self, *a, **k):
        cur["b0"] = time.perf_counter()
        out = await begin(self, *a, **k)
        cur["b1"], cur["rx0"] = time.perf_counter(), None
        return out

    async def collect_t(self, *a, **k):
        out = await collect(self, *a, **k)
        cur["c1"] = time.perf_counter()
        return out

    def record_t(self, t, *a, **k):
        r0 = time.perf_counter()
        record(self, t, *a, **k)
        r1 = time.perf_counter()
        cpu.append((time.process_time(), children_cpu_s()))
        if t > 1:
            rx0 = cur["rx0"] or cur["c1"]
            rec.append((cur["b0"] - cur["r1"], cur["b1"] - cur["b0"], rx0 - cur["b1"],
                        cur["c1"] - rx0, r1 - r0))
        cur["r1"] = r1

    def handle_t(self, i, msg, now):
        if cur.get("rx0") is None:
            cur["rx0"] = time.perf_counter()
        return handle(self, i, msg, now)

    RoundLoop._begin, RoundLoop._collect, RoundLoop._record = begin_t, collect_t, record_t
    FleetRound.handle = handle_t
    try:
        mission = bench_twin.bench_mission(count, rounds, None, 2.0)
        with tempfile.TemporaryDirectory() as tmp:
            server.run_mission(mission, Path(tmp) / "run", progress=False,
                               options=server.TwinOptions(telemetry_hz=2.0, land_wait_s=60.0))
    finally:
        RoundLoop._begin, RoundLoop._collect, RoundLoop._record = begin, collect, record
        FleetRound.handle = handle
    return rec


def main() -> int:
    count = int(sys.argv[1]) if len(sys.argv) > 1 else 50
    rounds = int(sys.argv[2]) if len(sys.argv) > 2 else 150
    rec = timed_run(count, rounds)
    total = 0.0
    for j, name in enumerate(PHASES):
        ms = [r[j] * 1e3 for r in rec]
        total += statistics.mean(ms)
        print(f"{name:22s} mean {statistics.mean(ms):7.2f} ms   median "
              f"{statistics.median(ms):7.2f} ms")
    print(f"total {total:.2f} ms per round -> {1e3 / total:.1f} rounds/s ({len(rec)} rounds)")
    if len(cpu) > 2:  # rounds 2..T, as the phases; CPU time is less sensitive to the load
        k = len(cpu) - 2
        srv = (cpu[-1][0] - cpu[1][0]) / k * 1e3
        emu = (cpu[-1][1] - cpu[1][1]) / k * 1e3
        print(f"CPU per round: server {srv:.2f} ms, emulator {emu:.2f} ms (sum {srv + emu:.2f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Per-run random streams, batched over runs.

A run's draws depend only on (seed, run index, stream name, draw shape), never on how many
runs are batched together: each run owns one `numpy.random.Generator` (SFC64, numpy's
fastest bit generator here) per (stream, shape),
spawned from `SeedSequence(seed, spawn_key=(run, stream, shape))`. Fixed-shape draws are
prefetched a few rounds at a time; numpy fills arrays element by element, so a prefetched
block equals the same draws made one round at a time. Fixed-shape draws are float32 (24-bit
uniforms, float32 ziggurat normals, served as float64): half the cost, ample for PSO
weights and sensor noise.

Per-pair draws (a D2D link's loss, a D2D inquiry's budget key) are counter-based: the uniform
of pair (receiver i, source j) in round t is a hash of (run key, t, i, j) (`pair_uniform`), so
the compiled neighbour search can draw only the pairs it needs, in any order, and a pair's
fate never depends on how many other pairs exist or on the other runs of the batch.
"""

from __future__ import annotations

import zlib
from collections.abc import Sequence

import numpy as np
from numba import njit

STREAMS = ("init", "pso", "sensor", "scheme", "channel", "budget")
_PREFETCH_FLOATS = 1 << 15  # per run and key: bounds memory at runs * 256 KiB
_MAX_PREFETCH = 64


class BatchRng:
    """Named per-run random streams; every draw is shaped (runs, *shape)."""

    def __init__(self, seed: int, runs: int | Sequence[int]) -> None:
        self.seed = int(seed)
        self.run_ids = list(range(runs)) if isinstance(runs, int) else [int(r) for r in runs]
        if not self.run_ids:
            raise ValueError("BatchRng needs at least one run")
        self._gens: dict[tuple, list[np.random.Generator]] = {}
        self._bufs: dict[tuple, list] = {}
        self._pair_keys: dict[str, np.ndarray] = {}

    @property
    def runs(self) -> int:
        """Number of runs in the batch."""
        return len(self.run_ids)

    def generators(self, stream: str, tag: tuple = ()) -> list[np.random.Generator]:
        """One Generator per run for `stream` (and an optional shape `tag`)."""
        key = (stream, tag)
        gens = self._gens.get(key)
        if gens is None:
            sid = STREAMS.index(stream)
            tag_id = zlib.crc32(repr(tag).encode())
            gens = [
                np.random.Generator(
                    np.random.SFC64(np.random.SeedSequence(self.seed, spawn_key=(r, sid, tag_id)))
                )
                for r in self.run_ids
            ]
            self._gens[key] = gens
        return gens

    def _draw(self, stream: str, method: str, shape: tuple[int, ...]) -> np.ndarray:
        key = (stream, method, shape)
        buf = self._bufs.get(key)
        if buf is None or buf[1] >= buf[0].shape[1]:
            size = max(1, int(np.prod(shape)))
            block = max(1, min(_MAX_PREFETCH, _PREFETCH_FLOATS // size))
            gens = self.generators(stream, (method, shape))
            arr = np.empty((len(gens), block, *shape), dtype=np.float32)
            for g, row in zip(gens, arr, strict=True):
                getattr(g, method)(dtype=np.float32, out=row)
            buf = [arr, 0]
            self._bufs[key] = buf
        out = np.ascontiguousarray(buf[0][:, buf[1]])
        buf[1] += 1
        return out

    def block32(self, stream: str, method: str, shape: tuple[int, ...],
                rounds: int) -> np.ndarray:
        """The next `rounds` draws of (stream, method, shape) at once: (runs, rounds, *shape)
        float32, the very values `rounds` successive `random32`/`normal32` calls return."""
        shape = tuple(int(s) for s in shape)
        key = (stream, method, shape)
        out = np.empty((self.runs, rounds, *shape), dtype=np.float32)
        buf, n = self._bufs.get(key), 0
        if buf is not None and buf[1] < buf[0].shape[1]:
            n = min(rounds, buf[0].shape[1] - buf[1])
            out[:, :n] = buf[0][:, buf[1]:buf[1] + n]
            buf[1] += n
        if n < rounds:
            for g, row in zip(self.generators(stream, (method, shape)), out, strict=True):
                getattr(g, method)(dtype=np.float32, out=row[n:])
        return out

    def random(self, stream: str, shape: tuple[int, ...]) -> np.ndarray:
        """Uniform [0, 1) draws shaped (runs, *shape), float64."""
        return self.random32(stream, shape).astype(np.float64)

    def normal(self, stream: str, shape: tuple[int, ...]) -> np.ndarray:
        """Standard normal draws shaped (runs, *shape), float64."""
        return self.normal32(stream, shape).astype(np.float64)

    def random32(self, stream: str, shape: tuple[int, ...]) -> np.ndarray:
        """`random` as the float32 values themselves (for the compiled kernels)."""
        return self._draw(stream, "random", tuple(int(s) for s in shape))

    def normal32(self, stream: str, shape: tuple[int, ...]) -> np.ndarray:
        """`normal` as the float32 values themselves (for the compiled kernels)."""
        return self._draw(stream, "standard_normal", tuple(int(s) for s in shape))

    def pair_keys(self, stream: str) -> np.ndarray:
        """(R,) uint64 keys of the counter-based per-pair draws of `stream` (see pair_uniform)."""
        keys = self._pair_keys.get(stream)
        if keys is None:
            sid = STREAMS.index(stream)
            tag_id = zlib.crc32(b"pair")
            keys = np.array([np.random.SeedSequence(self.seed, spawn_key=(r, sid, tag_id))
                             .generate_state(1, np.uint64)[0] for r in self.run_ids],
                            dtype=np.uint64)
            self._pair_keys[stream] = keys
        return keys

    def ragged_random(self, stream: str, counts: np.ndarray) -> np.ndarray:
        """Uniform draws, `counts[r]` of them for run r, concatenated in run order."""
        gens = self.generators(stream, ("ragged",))
        parts = [g.random(int(c)) for g, c in zip(gens, counts, strict=True)]
        return np.concatenate(parts) if parts else np.empty(0)


_GOLDEN = np.uint64(0x9E3779B97F4A7C15)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_U53 = 1.0 / 9007199254740992.0


@njit(cache=True, inline="always")
def _mix(z: np.uint64) -> np.uint64:
    """SplitMix64's finaliser (a bijection of uint64 with full avalanche)."""
    z = (z ^ (z >> np.uint64(30))) * _M1
    z = (z ^ (z >> np.uint64(27))) * _M2
    return z ^ (z >> np.uint64(31))


@njit(cache=True, inline="always")
def pair_uniform(key: np.uint64, t: int, i: int, j: int) -> float:
    """U[0, 1) of pair (i, j) in round t for a run's stream `key`: 53-bit, a pure function."""
    h = _mix(key + _GOLDEN * np.uint64(t + 1))
    h = _mix(h + _GOLDEN * np.uint64(i + 1))
    h = _mix(h + _GOLDEN * np.uint64(j + 1))
    return float(h >> np.uint64(11)) * _U53


@njit(cache=True)
def pair_uniforms(keys: np.ndarray, t: int, recv: np.ndarray, src: np.ndarray) -> np.ndarray:
    """`pair_uniform` for run r's pairs (recv[r, ...], src[r, ...]): same shape as recv."""
    out = np.empty(recv.shape)
    flat_out, flat_i, flat_j = out.reshape(-1), recv.reshape(-1), src.reshape(-1)
    per_run = flat_i.size // max(keys.size, 1)
    for n in range(flat_i.size):
        flat_out[n] = pair_uniform(keys[n // per_run], t, flat_i[n], flat_j[n])
    return out

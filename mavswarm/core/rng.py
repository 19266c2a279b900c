"""Per-run random streams, batched over runs, counter-based.

A run's draws depend only on (seed, run index, stream name, draw shape, call number), never
on how many runs are batched together nor on what other streams drew. Every draw is a pure
function: element e of call c of (stream, shape) for run r is SplitMix64 output number e + 1
of the state `round_state(key, c)`, where `key = stream_key(seed, r, stream, shape)`. So the
compiled offline loop (`core.fused`) computes a round's draws inside the kernel with the very
functions `BatchRng` uses (`fill_uniform32`, `fill_normal32`), and gets the very values a
call per round returns (`BatchRng.claim` hands it the keys and the call numbers). Fixed-shape
draws are float32: uniforms have 24 bits ((h >> 40) * 2^-24, as numpy's float32 uniforms),
normals come from a 256-layer ziggurat (Marsaglia & Tsang, numpy's double tables) on the
64-bit output, rounded to float32.

Per-pair draws (a D2D link's loss, a D2D inquiry's budget key) are counter-based too: the
uniform of pair (receiver i, source j) in round t is a hash of (run key, t, i, j)
(`pair_uniform`), so the compiled neighbour search can draw only the pairs it needs, in any
order. `generators` (numpy Generators per run) remain for draws of ragged size.
"""

from __future__ import annotations

import math
import zlib
from collections.abc import Sequence

import numpy as np
from numba import njit

STREAMS = ("init", "pso", "sensor", "scheme", "channel", "budget")
METHODS = ("random", "standard_normal")


class BatchRng:
    """Named per-run random streams; every draw is shaped (runs, *shape)."""

    def __init__(self, seed: int, runs: int | Sequence[int]) -> None:
        self.seed = int(seed)
        self.run_ids = list(range(runs)) if isinstance(runs, int) else [int(r) for r in runs]
        if not self.run_ids:
            raise ValueError("BatchRng needs at least one run")
        self._base = np.random.SeedSequence(self.seed).generate_state(1, np.uint64)[0]
        self._runs = np.array(self.run_ids, dtype=np.uint64)
        self._gens: dict[tuple, list[np.random.Generator]] = {}
        self._keys: dict[tuple, np.ndarray] = {}
        self._calls: dict[tuple, int] = {}
        self._pair_keys: dict[str, np.ndarray] = {}

    @property
    def runs(self) -> int:
        """Number of runs in the batch."""
        return len(self.run_ids)

    def generators(self, stream: str, tag: tuple = ()) -> list[np.random.Generator]:
        """One numpy Generator per run for `stream` (and an optional `tag`): for draws whose
        size varies per run (`ragged_random`) and for plug-in schemes."""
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

    def keys(self, stream: str, method: str, shape: tuple[int, ...]) -> np.ndarray:
        """(R,) uint64 keys of the fixed-shape draws (stream, method, shape), one per run."""
        tag = (stream, method, tuple(int(s) for s in shape))
        keys = self._keys.get(tag)
        if keys is None:
            tag_id = zlib.crc32(repr(tag[1:]).encode())
            keys = stream_keys(self._base, self._runs, STREAMS.index(stream), tag_id)
            self._keys[tag] = keys
        return keys

    def claim(self, stream: str, method: str, shape: tuple[int, ...],
              rounds: int) -> tuple[np.ndarray, int]:
        """Reserve the next `rounds` calls of (stream, method, shape): returns (keys, c0);
        call c0 + b is what the b-th of `rounds` successive `random32`/`normal32` calls
        would have returned (fill it with `fill_uniform32`/`fill_normal32`)."""
        shape = tuple(int(s) for s in shape)
        tag = (stream, method, shape)
        c0 = self._calls.get(tag, 0)
        self._calls[tag] = c0 + int(rounds)
        return self.keys(stream, method, shape), c0

    def _draw(self, stream: str, method: str, shape: tuple[int, ...]) -> np.ndarray:
        keys, c = self.claim(stream, method, shape, 1)
        out = np.empty((self.runs, *shape), dtype=np.float32)
        _fill_batch(keys, c, METHODS.index(method), out.reshape(self.runs, -1))
        return out

    def block32(self, stream: str, method: str, shape: tuple[int, ...],
                rounds: int) -> np.ndarray:
        """The next `rounds` draws of (stream, method, shape) at once: (runs, rounds, *shape)
        float32, the very values `rounds` successive `random32`/`normal32` calls return."""
        shape = tuple(int(s) for s in shape)
        keys, c0 = self.claim(stream, method, shape, rounds)
        out = np.empty((self.runs, rounds, *shape), dtype=np.float32)
        flat = out.reshape(self.runs, rounds, -1)
        for b in range(rounds):
            _fill_batch(keys, c0 + b, METHODS.index(method), flat[:, b])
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


@njit(cache=True)
def stream_keys(base: np.uint64, runs: np.ndarray, sid: int, tag_id: int) -> np.ndarray:
    """(R,) keys of one stream and shape: a hash of (seed's base state, run index, stream,
    shape tag)."""
    out = np.empty(runs.size, dtype=np.uint64)
    for n in range(runs.size):
        h = _mix(base + _GOLDEN * (runs[n] + np.uint64(1)))
        h = _mix(h + _GOLDEN * np.uint64(sid + 1))
        out[n] = _mix(h + _GOLDEN * np.uint64(tag_id + 1))
    return out


@njit(cache=True, inline="always")
def round_state(key: np.uint64, c: int) -> np.uint64:
    """The SplitMix64 state of call c of a stream with `key`."""
    return _mix(key + _GOLDEN * np.uint64(c + 1))


@njit(cache=True)
def fill_uniform32(key: np.uint64, c: int, out: np.ndarray) -> None:
    """Call c of a uniform stream: out (1-D float32) gets U[0, 1) with 24 bits each."""
    h = round_state(key, c)
    for e in range(out.size):
        out[e] = np.float32(np.int64(_mix(h + _GOLDEN * np.uint64(e + 1)) >> np.uint64(40))) \
            * np.float32(_U24)


@njit(cache=True)
def fill_normal32(key: np.uint64, c: int, out: np.ndarray) -> None:
    """Call c of a normal stream: out (1-D float32) gets N(0, 1) draws (ziggurat)."""
    h = round_state(key, c)
    for e in range(out.size):
        out[e] = np.float32(_ziggurat(h + _GOLDEN * np.uint64(e + 1)))


@njit(cache=True)
def _fill_batch(keys, c, method, out):
    for r in range(keys.size):
        if method == 0:
            fill_uniform32(keys[r], c, out[r])
        else:
            fill_normal32(keys[r], c, out[r])


def _ziggurat_tables() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Marsaglia & Tsang's 256-layer tables for 52-bit magnitudes (numpy's double tables)."""
    n, m1, dn, vn = 256, 2.0 ** 52, _ZIG_R, 4.92867323399e-3
    k, w, f = np.zeros(n, np.uint64), np.zeros(n), np.zeros(n)
    tn = dn
    q = vn / math.exp(-0.5 * dn * dn)
    k[0], k[1] = np.uint64(dn / q * m1), 0
    w[0], w[n - 1] = q / m1, dn / m1
    f[0], f[n - 1] = 1.0, math.exp(-0.5 * dn * dn)
    for i in range(n - 2, 0, -1):
        dn = math.sqrt(-2.0 * math.log(vn / dn + math.exp(-0.5 * dn * dn)))
        k[i + 1] = np.uint64(dn / tn * m1)
        tn = dn
        f[i] = math.exp(-0.5 * dn * dn)
        w[i] = dn / m1
    return k, w, f


_ZIG_R = 3.6541528853610088
_U24 = 1.0 / 16777216.0
_ZIG_K, _ZIG_W, _ZIG_F = _ziggurat_tables()
_MASK52 = np.uint64(0x000FFFFFFFFFFFFF)


@njit(cache=True, inline="always")
def _next_double(s: np.uint64) -> tuple[np.uint64, float]:
    s = s + _GOLDEN
    return s, float(_mix(s) >> np.uint64(11)) * _U53


@njit(cache=True, inline="always")
def _ziggurat(s: np.uint64) -> float:
    """One N(0, 1) from the SplitMix64 sequence whose first state is s (numpy's algorithm)."""
    kt, wt, ft = _ZIG_K, _ZIG_W, _ZIG_F
    z = _mix(s)
    s = z  # the (rare) extra draws continue from the output: a sequence of their own
    while True:
        idx = int(z & np.uint64(0xFF))
        z = z >> np.uint64(8)
        neg = (z & np.uint64(1)) != 0
        rabs = (z >> np.uint64(1)) & _MASK52
        x = float(np.int64(rabs)) * wt[idx]  # < 2^52: the signed conversion is exact
        if neg:
            x = -x
        if rabs < kt[idx]:
            return x
        if idx == 0:
            while True:
                s, u1 = _next_double(s)
                s, u2 = _next_double(s)
                xx = -math.log1p(-u1) / _ZIG_R
                yy = -math.log1p(-u2)
                if yy + yy > xx * xx:
                    return -(_ZIG_R + xx) if (rabs >> np.uint64(8)) & np.uint64(1) else \
                        _ZIG_R + xx
        else:
            s, u = _next_double(s)
            if (ft[idx - 1] - ft[idx]) * u + ft[idx] < math.exp(-0.5 * x * x):
                return x
        s = s + _GOLDEN
        z = _mix(s)

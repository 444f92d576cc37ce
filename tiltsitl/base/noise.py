"""Counter-based Gaussian noise for the compiled core: draw i of a stream is a pure function of (key, i).

A vehicle's sensor noise at control step k must not depend on which thread steps it, on how a run is
cut into ``advance`` calls, or on how many vehicles share a batch. So nothing is carried from one draw to
the next: the stream key is the SplitMix64 hash of (seed, vehicle), and uniform i is SplitMix64's output
at position i of the stream that starts at that key (Steele, Lea and Flood, "Fast splittable pseudorandom
number generators", OOPSLA 2014: state_i = key + i * gamma, output = mix(state_i)). Two uniforms make one
standard normal by Box-Muller (the cosine branch only, so normal j reads uniforms 2j and 2j + 1).
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from tiltsitl.base.math3d import jit  # compiled on its own, inlined by LLVM (math3d: why)

# SplitMix64's constants (the golden-ratio increment and the two multipliers of its finaliser)
_GAMMA = np.uint64(0x9E3779B97F4A7C15)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
# numba promotes uint64 op int64 to float64: every shift count is a uint64 as well
_S30, _S27, _S31, _S11 = np.uint64(30), np.uint64(27), np.uint64(31), np.uint64(11)
_TWO_M53 = 1.0 / 9007199254740992.0  # 2^-53: a 53-bit integer to a double in [0, 1)
_STREAM_SALT = np.uint64(0xD1B54A32D192ED03)  # keeps (seed, vehicle) from colliding with (vehicle, seed)


@jit
def mix64(z):
    """SplitMix64's finaliser: a bijection of the 64-bit integers with full avalanche."""
    z = (z ^ (z >> _S30)) * _M1
    z = (z ^ (z >> _S27)) * _M2
    return z ^ (z >> _S31)


@jit
def stream_key(seed, vehicle):
    """The key of vehicle ``vehicle``'s stream under ``seed`` (both whole numbers >= 0)."""
    return mix64(mix64(np.uint64(seed) + _GAMMA) ^ (np.uint64(vehicle) * _STREAM_SALT))


@jit
def uniform(key, i):
    """Uniform draw i of the stream ``key``, in (0, 1]: never 0, so that log() in Box-Muller is finite."""
    return (float(mix64(key + (np.uint64(i) + np.uint64(1)) * _GAMMA) >> _S11) + 1.0) * _TWO_M53


@jit
def normal(key, j):
    """Standard normal draw j of the stream ``key`` (Box-Muller on uniforms 2j and 2j + 1)."""
    u1 = uniform(key, 2 * j)
    u2 = uniform(key, 2 * j + 1)
    return math.sqrt(-2.0 * math.log(u1)) * math.cos(2.0 * math.pi * u2)


@jit
def normal3(key, j, sigma):
    """Three independent normals of standard deviation ``sigma``: draws j, j + 1, j + 2."""
    return (sigma * normal(key, j), sigma * normal(key, j + 1), sigma * normal(key, j + 2))


@nb.njit(cache=True, nogil=True)
def normals(seed, vehicle, start, count):
    """``count`` standard normals of one stream from draw ``start`` (a NumPy array, for tests and tools)."""
    key = stream_key(seed, vehicle)
    out = np.empty(count)
    for j in range(count):
        out[j] = normal(key, start + j)
    return out

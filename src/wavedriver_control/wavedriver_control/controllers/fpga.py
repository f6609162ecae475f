"""FPGA feasibility of an MLP controller: OUR analytic resource/latency model, not a synthesis result.

The paper (section "FPGAs") estimated, with rule4ml for an AMD Alveo U200 (XCU200), that a
network of 111 nodes per layer at ap_fixed<16,6> with reuse factor 1 takes 266.48 clock
cycles (~2.66 us at 100 MHz) and 3.39 % of the DSPs, 2.01 % of the BRAMs, 46.46 % of the LUTs.
We have neither rule4ml nor HLS here, so this module counts, for dense layers n_in -> n_out:

* multiplications per layer n_in * n_out; with reuse factor R each multiplier is used R times,
  so ceil(n_in n_out / R) multipliers;
* DSP slices per multiplier: 0 if the fixed-point width is below ``lut_mult_bits`` (small
  products go to LUTs, as HLS does), else ceil(W / 27) * ceil(W / 18) (DSP48E2 is 27 x 18);
* latency of one layer, two dataflow styles:
    - "parallel" (hls4ml io_parallel): R cycles of multiplies + ceil(log2 n_in) adder-tree levels
      + ``pipeline_cycles`` (DSP pipeline, bias, activation registers);
    - "stream" (io_stream, one input value per cycle): n_in * R cycles + the same overhead;
* weight storage: n_weights * W bits in 36 kb BRAMs when R > 1 (with R = 1 weights are
  constants folded into logic: no BRAM);
* reuse factors per layer: hls4ml builds a dense layer only with a reuse factor that splits its
  n_in * n_out multiplications evenly over its multipliers (:func:`valid_reuse_factor`, the rule of
  hls4ml's FPGA backend); a requested R becomes, in each layer, the smallest valid factor >= R
  (``layer_reuse_factors``; hls4ml itself takes the closest valid one, possibly smaller, and warns).
  ``hls4ml_valid=False`` uses R as given in every layer.

The counts are upper bounds on DSPs (HLS folds constant multiplications, zero weights, etc. into
LUTs, which is why the paper's DSP share is small) and first-order latencies; they are meant to
show the orders of magnitude against the 1.5 ms loop latency, not to replace synthesis.

A design whose DSPs or BRAMs exceed the device cannot be built, so it has no latency: ``estimate``
then leaves ``latency_cycles`` / ``latency_s`` None and reports instead the smallest reuse factor
that fits (``fit_reuse_factor``, searched by :func:`min_reuse_to_fit`), its per-layer factors, DSPs
and latency (``fit_*``).  For the paper's 111-111-111-1 network at 16 bits, reuse factor 1 needs
24,753 DSPs (362 % of the XCU200) and has no latency; hls4ml's valid factors for a 111 x 111 layer
are 1, 3, 37, 111, ...; 3 needs 8,251 DSPs (121 %), 37 needs 669 (9.8 %) and is the first that fits.
"""
from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass

import numpy as np

from wavedriver_sim.errors import require

# AMD UltraScale+ XCU200 totals (paper's table)
XCU200 = {"luts": 1_182_000, "registers": 2_364_000, "dsps": 6_840, "bram36": 2_160}
# The paper's rule4ml estimate for the 111-node network
PAPER_111 = {"layers": [111, 111, 111, 1], "precision": "ap_fixed<16,6>", "reuse_factor": 1,
             "latency_cycles": 266.48, "clock_hz": 100e6, "latency_s": 2.66e-6,
             "dsp_fraction": 0.0339, "bram_fraction": 0.0201, "lut_fraction": 0.4646}


@dataclass
class FPGAEstimate:
    """Our analytic estimate for one MLP (see the module docstring). Latency in cycles and s.

    ``latency_cycles`` / ``latency_s`` are None when the design does not fit the device (``fits``
    False); the ``fit_*`` fields then describe the smallest reuse factor that fits (all None if none
    does).  For a design that fits they repeat its own reuse factor, DSPs and latency.
    """

    layers: list
    width_bits: int
    reuse_factor: int
    clock_hz: float
    style: str
    layer_reuse_factors: list
    multiplications: int
    multipliers: int
    dsps: int
    bram36: int
    latency_cycles: int | None
    latency_s: float | None
    dsp_fraction: float
    bram_fraction: float
    fits_dsps: bool
    fits_bram: bool
    fits: bool
    fit_reuse_factor: int | None
    fit_layer_reuse_factors: list | None
    fit_dsps: int | None
    fit_dsp_fraction: float | None
    fit_latency_cycles: int | None
    fit_latency_s: float | None

    def to_dict(self) -> dict:
        return {**asdict(self), "label": "analytic model (ours), not synthesis"}


@dataclass(frozen=True)
class _Counts:
    layer_reuse: list
    multiplications: int
    multipliers: int
    dsps: int
    bram36: int
    cycles: int


def valid_reuse_factor(n_in: int, n_out: int, reuse_factor: int) -> bool:
    """Whether hls4ml accepts ``reuse_factor`` for a dense layer n_in -> n_out (its FPGA backend's rule).

    The n_in * n_out multiplications must split evenly over ceil(n_in n_out / R) multipliers: R divides
    n_in * n_out; below n_in the multiplier count is a multiple of n_out; from n_in on R is a multiple of n_in.
    """
    multiplier_limit = math.ceil(n_in * n_out / min(n_in, reuse_factor))
    ok = multiplier_limit % n_out == 0 or reuse_factor >= n_in
    ok = ok and (reuse_factor % n_in == 0 or reuse_factor < n_in)
    return ok and (n_in * n_out) % reuse_factor == 0


def layer_reuse_factor(n_in: int, n_out: int, reuse_factor: int, hls4ml_valid: bool = True) -> int:
    """The reuse factor one layer gets for a requested ``reuse_factor``: the smallest valid one >= it."""
    if not hls4ml_valid:
        return reuse_factor
    r = min(reuse_factor, n_in * n_out)  # n_in * n_out (one multiplier) is always valid
    while not valid_reuse_factor(n_in, n_out, r):
        r += 1
    return r


def _check(layers, width_bits: int, reuse_factor: int, clock_hz: float, style: str) -> list[int]:
    layers = [int(n) for n in layers]
    require(len(layers) >= 2 and all(n >= 1 for n in layers), f"layers must be >= 2 positive sizes, got {layers}")
    require(2 <= width_bits <= 64, f"width_bits must be in [2, 64], got {width_bits}")
    require(reuse_factor >= 1, f"reuse_factor must be >= 1, got {reuse_factor}")
    require(clock_hz > 0, f"clock_hz must be > 0, got {clock_hz}")
    require(style in ("parallel", "stream"), f"style must be 'parallel' or 'stream', got {style!r}")
    return layers


def _counts(layers: list[int], width_bits: int, reuse_factor: int, style: str, pipeline_cycles: int,
            lut_mult_bits: int, hls4ml_valid: bool) -> _Counts:
    dsp_per_mult = 0 if width_bits < lut_mult_bits else math.ceil(width_bits / 27) * math.ceil(width_bits / 18)
    mults = multipliers = cycles = weights = 0
    layer_reuse = []
    for n_in, n_out in zip(layers[:-1], layers[1:]):
        r = layer_reuse_factor(n_in, n_out, reuse_factor, hls4ml_valid)
        layer_reuse.append(r)
        mults += n_in * n_out
        weights += n_in * n_out + n_out
        multipliers += math.ceil(n_in * n_out / r)
        work = r if style == "parallel" else n_in * r
        cycles += work + math.ceil(math.log2(max(n_in, 2))) + pipeline_cycles
    bram = 0 if max(layer_reuse) == 1 else math.ceil(weights * width_bits / 36_864)
    return _Counts(layer_reuse, mults, multipliers, multipliers * dsp_per_mult, bram, cycles)


def _fits(c: _Counts, device: dict) -> bool:
    return c.dsps <= device["dsps"] and c.bram36 <= device["bram36"]


def min_reuse_to_fit(layers, width_bits: int = 16, device: dict = XCU200, *, pipeline_cycles: int = 5,
                     lut_mult_bits: int = 10, hls4ml_valid: bool = True) -> int | None:
    """Smallest requested reuse factor whose design (all multiplies in DSPs) fits ``device``; None if none does.

    Returns the first such factor that some layer can actually use (a valid factor of one layer), so
    with ``hls4ml_valid`` it is one of the per-layer factors of the design.
    """
    layers = _check(layers, width_bits, 1, 1.0, "parallel")
    pairs = list(zip(layers[:-1], layers[1:]))
    for r in range(1, max(a * b for a, b in pairs) + 1):
        if hls4ml_valid and not any(valid_reuse_factor(a, b, r) for a, b in pairs):
            continue
        if _fits(_counts(layers, width_bits, r, "parallel", pipeline_cycles, lut_mult_bits, hls4ml_valid), device):
            return r
    return None


def estimate(layers, width_bits: int = 16, reuse_factor: int = 1, clock_hz: float = 100e6,
             style: str = "parallel", pipeline_cycles: int = 5, lut_mult_bits: int = 10,
             device: dict = XCU200, hls4ml_valid: bool = True) -> FPGAEstimate:
    """Analytic FPGA estimate for an MLP with node counts ``layers`` = [n_input, hidden..., n_output].

    A design that does not fit ``device`` gets no latency, and the smallest reuse factor that does
    fit instead (see :class:`FPGAEstimate`).
    """
    layers = _check(layers, width_bits, reuse_factor, clock_hz, style)
    args = (pipeline_cycles, lut_mult_bits, hls4ml_valid)
    c = _counts(layers, width_bits, reuse_factor, style, *args)
    fits = _fits(c, device)
    fit_r = reuse_factor if fits else min_reuse_to_fit(layers, width_bits, device, pipeline_cycles=pipeline_cycles,
                                                       lut_mult_bits=lut_mult_bits, hls4ml_valid=hls4ml_valid)
    f = c if fits else (None if fit_r is None else _counts(layers, width_bits, fit_r, style, *args))
    return FPGAEstimate(
        layers, width_bits, reuse_factor, clock_hz, style, c.layer_reuse, c.multiplications, c.multipliers,
        c.dsps, c.bram36, c.cycles if fits else None, c.cycles / clock_hz if fits else None,
        c.dsps / device["dsps"], c.bram36 / device["bram36"], c.dsps <= device["dsps"],
        c.bram36 <= device["bram36"], fits, fit_r, None if f is None else f.layer_reuse,
        None if f is None else f.dsps, None if f is None else f.dsps / device["dsps"],
        None if f is None else f.cycles, None if f is None else f.cycles / clock_hz)


def cpu_latency_numpy(layers, n_steps: int = 2000, seed: int = 0) -> float:
    """Median wall time (s) of one float32 MLP forward pass (batch 1, ReLU) in numpy on this CPU."""
    rng = np.random.default_rng(seed)
    ws = [rng.standard_normal((a, b)).astype(np.float32) / np.sqrt(a) for a, b in zip(layers[:-1], layers[1:])]
    bs = [np.zeros(b, np.float32) for b in layers[1:]]
    x = rng.standard_normal(layers[0]).astype(np.float32)
    times = np.empty(n_steps)
    for i in range(n_steps):
        t = time.perf_counter()
        h = x
        for j, (w, b) in enumerate(zip(ws, bs)):
            h = h @ w + b
            if j < len(ws) - 1:
                h = np.maximum(h, 0.0)
        times[i] = time.perf_counter() - t
    return float(np.median(times))

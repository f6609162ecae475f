"""Speed figures of the controllers and the time-domain loop (prints; never asserts).

    PYTHONPATH=src/wavedriver_sim:src/wavedriver_wfs:src/wavedriver_control python benchmarks/controllers.py

Prints: loop_sim frames/s with the integrator and LQG (4 modes), the time-domain integrator
optimisation time, the NN observe() latency and an MLP forward pass on the CPU (numpy and, if
installed, torch), and our analytic FPGA estimate beside the paper's 111-node figure.
"""
import time

import numpy as np

from wavedriver_control.controllers import fpga
from wavedriver_control.controllers.integrator import LeakyIntegrator, optimize_time_domain
from wavedriver_control.controllers.lqg import LQGController
from wavedriver_control.model.loop_sim import LoopTiming, simulate
from wavedriver_sim.physics.disturbances import generate_modal_series


def main() -> None:
    tm = LoopTiming()
    n_frames, n_modes = 12_000, 4
    d = generate_modal_series(n_modes, n_frames * 10, tm.dt, 100e-12, 2.0, -2.0, f_max=5.0,
                              rng=np.random.default_rng(0))
    for name, ctrl in (("integrator", LeakyIntegrator(n_modes, 1.16, 0.46)),
                       ("LQG-AR(2)", LQGController(n_modes, 0.95, -0.34, (64e-12) ** 2, (6.3e-12) ** 2, tm))):
        t = time.perf_counter()
        simulate(ctrl, d, tm)
        dt = time.perf_counter() - t
        print(f"loop_sim {name:12s}: {n_frames / dt:9.0f} frames/s ({n_modes} modes, 10 subframes)")
    t = time.perf_counter()
    optimize_time_domain(d[:60_000], tm, min_gain_margin=1.0, min_phase_margin_deg=0.0, refine=False)
    print(f"time-domain integrator optimisation (20x20 grid, 6000 frames, {n_modes} modes): "
          f"{time.perf_counter() - t:.1f} s")
    for layers in (fpga.PAPER_111["layers"], [201, 256, 256, 1], [201, 1024, 1024, 1]):
        print(f"CPU numpy MLP {layers}: {fpga.cpu_latency_numpy(layers) * 1e6:.1f} us per forward pass")
    try:
        from wavedriver_control.controllers.nn import NNController, inference_latency_s
    except ModuleNotFoundError:
        print("torch not installed: NN observe() latency not measured")
    else:
        for hidden in ((256, 256), (1024, 1024)):
            lat = inference_latency_s(NNController(1, n_history=100, hidden=hidden), 1000)
            print(f"NN observe() latency, hidden {hidden}, 1 mode: {lat * 1e6:.1f} us (torch, incl. buffers)")
    print("FPGA (OUR analytic model, not synthesis) vs paper (rule4ml):")
    p = fpga.PAPER_111
    print(f"  paper 111-node, {p['precision']}, R=1: {p['latency_cycles']} cycles = {p['latency_s'] * 1e6:.2f} us "
          f"at 100 MHz, DSP {100 * p['dsp_fraction']:.2f} %")
    for style in ("parallel", "stream"):
        e = fpga.estimate(p["layers"], 16, 1, style=style)
        if e.fits and e.latency_s is not None:
            print(f"  ours  111-node {style:8s} R=1: {e.latency_cycles} cycles = {e.latency_s * 1e6:.2f} us, "
                  f"{e.multipliers} multipliers, DSP upper bound {100 * e.dsp_fraction:.0f} %")
        else:
            print(f"  ours  111-node {style:8s} R=1: does not fit ({e.multipliers} multipliers, DSP upper bound "
                  f"{100 * e.dsp_fraction:.0f} %): no latency")
    r = fpga.min_reuse_to_fit(p["layers"])
    if r is None:
        print("  ours  111-node parallel: no reuse factor fits the device")
        return
    e = fpga.estimate(p["layers"], 16, r)
    assert e.latency_s is not None
    print(f"  ours  111-node parallel, all multiplies in DSPs: smallest reuse that fits {r} (per layer "
          f"{e.layer_reuse_factors}), {e.latency_cycles} cycles = {e.latency_s * 1e6:.2f} us, "
          f"DSP {100 * e.dsp_fraction:.0f} %, BRAM {100 * e.bram_fraction:.1f} %")


if __name__ == "__main__":
    main()

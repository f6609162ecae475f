"""The physics of a graph frame alone: the nodes' library objects stepped in a plain loop, no ROS.

    set +u; source tools/env.sh; python benchmarks/physics.py [--scenario default] [--frames 3000] [--json]

For the scenario's parameters (as the launcher resolves them), the same objects the nodes build at configure:
the telescope model, the LGS spacecraft model, the LGS WFS's two calibrated frame sensors with photon noise,
the HBDM's segment stage and tip/tilt/focus controller, the M1 loop's stage, the PL WFS's sensor; each base
frame does what the nodes do for it (the M1 frame every m1_ratio frames, the PL frame every pl_ratio).  No
messages, no recorder: ``benchmarks/graph.py`` divides its lockstep time per frame by this one (the graph's
overhead).  ``--messages`` adds the CDR encode and decode of the frame's messages (what the graph cannot
avoid sending, even in process).
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from collections import defaultdict

import numpy as np


def build(scenario: str = "default", overrides: tuple[str, ...] = ()) -> dict:
    """The scenario's library objects, as the nodes build them (calibrated sensors from the user's cache)."""
    from wavedriver_control.controllers.loop import LoopController, loop_timing
    from wavedriver_control.controllers.offload import HbdmSegmentStage, M1Stage
    from wavedriver_sim.graph import manifest
    from wavedriver_sim.graph.launch.plan import resolve_scenario
    from wavedriver_sim.graph.scenario import load_scenario, n_segment_modes
    from wavedriver_sim.physics.conventions import N_TTF
    from wavedriver_sim.physics.photometry import photons_per_frame
    from wavedriver_sim.physics.spacecraft import FormationConfig, LGSFormation
    from wavedriver_sim.physics.telescope_model import TelescopeConfig, TelescopeModel
    from wavedriver_wfs.calibration.cache import frame_sensor

    sc = load_scenario(resolve_scenario(scenario), manifest.load().tables(), list(overrides), None)
    tel, lgs, pl, hb, m1 = (sc.nodes[n] for n in ("telescope", "lgs_wfs", "pl_wfs", "hbdm_loop",
                                                    "m1_metrology_loop"))
    r = sc.rates
    n_seg = n_segment_modes(tel)
    model = TelescopeModel(TelescopeConfig(
        n_segment_modes=n_seg, base_rate_hz=r.base_rate_hz, subframes=tel["subframes"], m1_ratio=r.m1_ratio,
        hbdm=r.hbdm, tau_s=tel["tau_s"], duration_s=tel["duration_s"], seed=tel["seed"],
        segment_wfe_m=tel["segment_wfe_in_pm"] * 1e-12, ttf_wfe_m=tel["ttf_wfe_in_pm"] * 1e-12, f0_hz=tel["f0_hz"],
        alpha=tel["alpha"], psd_form=tel["psd_form"], band_max_hz=tel["band_max_hz"], ngs_ratio=r.pl_ratio))
    sp = sc.nodes["lgs_spacecraft"]
    spacecraft = LGSFormation(FormationConfig(
        range_m=sp["range_m"] or None, accel_max_m_s2=sp["accel_max_m_s2"], burn_period_s=sp["burn_period_s"],
        box_half_width_m=sp["box_half_width_m"], laser_power_w=sp["laser_power_w"],
        laser_divergence_full_rad=sp["laser_divergence_full_rad"], pointing_jitter_rad=sp["pointing_jitter_rad"]),
        np.random.default_rng(sp["seed"]))
    if not r.hbdm:  # M1 alone: no LGS, no PL, no HBDM
        m1_ctrl = LoopController(m1["controller"], n_seg, loop_timing(1.0 / r.base_rate_hz, m1["tau_s"]),
                                 gain=m1["gain"], leak=m1["leak"])
        return {"wavedriver": False, "n_frames": model.n_frames, "model": model, "n_seg": n_seg,
                "rng": np.random.default_rng(1), "m1": M1Stage("metrology", m1_ctrl),
                "m1_noise_m": m1["metrology_noise_pm"] * 1e-12}
    segments, _ = frame_sensor(lgs["wfs"], lgs["pupil"], "segments", lgs["pixels_per_pupil"])
    ttf, _ = frame_sensor(lgs["wfs"], lgs["pupil"], "ttf", lgs["pixels_per_pupil"])
    pl_pixels = pl["zwfs_pixels_per_pupil"] if pl["wfs"] == "zwfs" else None
    pl_extra = ({"geometry": pl["lantern"], "f_number": pl["f_number"], "flux": pl["flux"]}
                if pl["wfs"].startswith("pl-") else {})
    ngs, _ = frame_sensor(pl["wfs"], "circular" if pl["wfs"] == "zwfs" else pl["pupil"], "ttf", pl_pixels,
                          **pl_extra)
    dt = 1.0 / r.base_rate_hz
    seg_ctrl = LoopController(hb["controller"], n_seg, loop_timing(dt, hb["tau_s"]), gain=hb["gain"], leak=hb["leak"])
    return {
        "wavedriver": r.hbdm, "n_frames": model.n_frames, "model": model, "spacecraft": spacecraft, "dt": dt,
        "segments": segments, "ttf": ttf, "ngs": ngs, "n_seg": n_seg, "rng": np.random.default_rng(1),
        "lgs_photons": photons_per_frame(lgs["lgs_mv"], exposure_s=dt, throughput=lgs["throughput"]),
        "ngs_photons": photons_per_frame(pl["ngs_mv"], exposure_s=r.pl_ratio * dt, throughput=pl["throughput"]),
        "hbdm": HbdmSegmentStage(seg_ctrl, r.m1_ratio, compensation=hb["m1_compensation"],
                                 stroke_m=hb["hbdm_stroke_pm"] * 1e-12),
        "ttf_ctrl": LoopController(hb["ttf_controller"], N_TTF, loop_timing(r.pl_ratio * dt, hb["tau_s"]),
                                   gain=hb["ttf_gain"], leak=hb["ttf_leak"]),
        "m1": M1Stage(m1["mode"], LoopController(m1["controller"], n_seg, loop_timing(r.m1_ratio * dt, m1["tau_s"]),
                                                 gain=m1["gain"], leak=m1["leak"])),
        "m1_noise_m": m1["metrology_noise_pm"] * 1e-12,
    }


def run(objects: dict, frames: int) -> dict[str, float]:
    """Step ``frames`` base frames; seconds spent per part."""
    o = objects
    model, n_seg, rng = o["model"], o["n_seg"], o["rng"]
    spent: dict[str, float] = defaultdict(float)
    offload: dict[int, np.ndarray] = {}
    ttf_command = np.zeros(3)
    clock = time.perf_counter
    for _ in range(min(frames, o["n_frames"])):
        t0 = clock()
        out = model.step()
        t1 = clock()
        if not o["wavedriver"]:  # M1 alone: its frame is the base frame
            if out.m1_frame is not None:
                metrology = out.m1_error + o["m1_noise_m"] * rng.standard_normal(n_seg)
                model.apply_m1(out.m1_frame, o["m1"].step(metrology)[0])
            spent["telescope"] += t1 - t0
            spent["loops"] += clock() - t1
            continue
        state = o["spacecraft"].step(o["dt"])
        t2 = clock()
        truth = out.residual
        o["segments"].measure(truth[:n_seg], o["lgs_photons"], rng)
        lgs_noisy, _ = o["ttf"].measure(truth[n_seg:] + state.zernike_m, o["lgs_photons"], rng)
        measured = truth[:n_seg]  # the segment reading's noise is below a pm: its value does not change the work
        t3 = clock()
        m1_now = None
        if out.m1_frame is not None:
            metrology = out.m1_error + o["m1_noise_m"] * rng.standard_normal(n_seg)
            m1_now, _ = o["m1"].step(metrology, offload.pop(out.m1_frame, None))
            model.apply_m1(out.m1_frame, m1_now)
        command, done = o["hbdm"].step(out.frame, measured, m1_command=m1_now)
        offload.update(done)
        t4 = clock()
        if out.ngs_frame is not None:
            noisy, clean = o["ngs"].measure(out.ngs_residual, o["ngs_photons"], rng)
            ttf_command = o["ttf_ctrl"].observe(noisy, clean)
        t5 = clock()
        model.apply_hbdm(out.frame, np.concatenate((command, ttf_command)))
        t6 = clock()
        spent["telescope"] += (t1 - t0) + (t6 - t5)
        spent["spacecraft"] += t2 - t1
        spent["lgs_wfs"] += t3 - t2
        spent["loops"] += t4 - t3
        spent["pl_wfs"] += t5 - t4
    return dict(spent)


def message_cost(frames: int = 2000, n_modes: int = 114) -> float:
    """Seconds per frame to encode and decode a frame's lockstep messages (residual, disturbance, LGS state,
    LGS measurement, HBDM command, clock) as the nodes build them."""
    from wavedriver_sim.graph import messages as m

    mc, wm = m.message("wavedriver_msgs/msg/ModalCoefficients"), m.message("wavedriver_msgs/msg/WfsMeasurement")
    ac, clock = m.message("wavedriver_msgs/msg/ActuatorCommand"), m.message("rosgraph_msgs/msg/Clock")
    values = np.random.default_rng(0).standard_normal(n_modes)
    t0 = time.perf_counter()
    for k in range(frames):
        header = m.header(k * 10_000_000, "pupil")
        for msg in (mc(header=header, frame=k, basis="b", first_mode=0, coefficients=m.float64s(values)),
                    mc(header=header, frame=k, basis="b", first_mode=0, coefficients=m.float64s(values)),
                    wm(header=header, sensor_id="lgs_wfs", wfs_type="zwfs", frame=k, basis="b", first_mode=0,
                       coefficients=m.float64s(values), noiseless_coefficients=m.float64s(values),
                       photons_per_frame=1.0, exposure_time=0.01, photon_noise=True),
                    ac(header=header, actuator=1, frame=k, basis="b", first_mode=0, command=m.float64s(values)),
                    clock(clock=m.stamp(k * 10_000_000))):
            m.decode(m.encode(msg), msg.__msgtype__)
    return (time.perf_counter() - t0) / frames


def physics_ms_per_frame(scenario: str = "default", frames: int = 3000, overrides: tuple[str, ...] = ()) -> dict:
    """The physics per frame (ms) of ``scenario``, total and by part, over ``frames`` frames after 200 to warm."""
    objects = build(scenario, overrides)
    run(objects, 200)
    n = min(frames, objects["n_frames"] - 200)
    spent = run(objects, n)
    parts = {k: 1e3 * v / n for k, v in spent.items()}
    return {"frames": n, "total_ms": sum(parts.values()), "parts_ms": parts}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenario", default="default")
    parser.add_argument("--frames", type=int, default=3000)
    parser.add_argument("--messages", action="store_true", help="also time the frame's CDR encode and decode")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    doc = physics_ms_per_frame(args.scenario, args.frames)
    if args.messages:
        doc["messages_ms"] = 1e3 * message_cost()
    if args.json:
        print(json.dumps(doc, indent=1))
        return
    parts = ", ".join(f"{k} {v:.3f}" for k, v in doc["parts_ms"].items())
    print(f"physics of a {args.scenario} frame: {doc['total_ms']:.3f} ms ({parts}; {doc['frames']} frames)")
    if args.messages:
        print(f"CDR encode + decode of a frame's lockstep messages: {doc['messages_ms']:.3f} ms")


if __name__ == "__main__":
    try:
        main()
    except KeyboardInterrupt:
        sys.exit(130)

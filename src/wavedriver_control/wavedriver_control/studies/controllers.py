"""The paper's controller comparison on the 10 Hz M1 loop (section "Reinforcement Learning", Fig. "control").

Potier-like input (f0 = 2 Hz, alpha = -2, 100 pm rms over [1/600 s, 5 Hz], same spectral shape
above 5 Hz at the 100 Hz subframe rate), white WFS noise from the 1D budget's noise PSD (mv, beta),
Ts = 0.1 s, latency 1.5 ms.  Every controller is tuned/identified/trained on one realisation
(``train``) and evaluated on another (``test``) with the same noise draw for all of them:

* integrator, 1D-budget optimum (the paper's hwo1dGUI grid) simulated in the time domain;
* integrator, time-domain optimum (exact discrete stability, no extra margins);
* LQG-AR(2) identified from the time-domain integrator's pseudo-open-loop telemetry;
* NN (if torch is installed) trained by perfect prediction and/or DDPG-style;
* the perfect-prediction floor (not a controller: c_k = the true future hold average), the
  best any controller can do with a 10 Hz zero-order hold.

Residuals are rms over modes (sqrt of the mean variance), integrated over [1/600 s, 5 Hz]
(``residual_pm``, the band of the 1D budget) and over [1/600 s, 50 Hz] (``residual_total_pm``,
including the subframe content above the loop Nyquist).
"""
from __future__ import annotations

import sys
import time
from dataclasses import asdict, dataclass
from functools import partial

import numpy as np

from wavedriver_control.controllers import Controller
from wavedriver_control.controllers.integrator import LeakyIntegrator, optimize_1d, optimize_time_domain
from wavedriver_control.controllers.lqg import LQGController
from wavedriver_control.model import budget
from wavedriver_control.model.loop_sim import LoopResult, LoopTiming, noise_rms_from_psd, simulate, zoh_average
from wavedriver_sim.errors import require
from wavedriver_sim.physics.conventions import BAND_MIN_HZ, SIGMA_10_M, SIGMA_10_PM
from wavedriver_sim.physics.disturbances import generate_modal_series


@dataclass
class StudyConfig:
    """Study inputs (SI units)."""

    n_modes: int = 4
    n_frames: int = 12_000  # per realisation (train and test), 20 min at 10 Hz
    seed: int = 0
    wfe_in: float = 100e-12
    f0: float = 2.0
    alpha: float = -2.0
    frame_period: float = 0.1
    subframes: int = 10
    latency: float = 1.5e-3
    mv: float = -3.0
    beta: float = 0.5
    nn: bool = True
    nn_training: str = "supervised"  # supervised | ddpg | both
    nn_hidden: tuple = (256, 256)
    nn_epochs: int = 4
    nn_rounds: int = 2

    def __post_init__(self):
        require(1 <= self.n_modes <= 64, f"n_modes must be in [1, 64], got {self.n_modes}")
        require(self.n_frames >= 6000,
                f"n_frames must be >= 6000 (10 min at 10 Hz for the 1/600 Hz band), got {self.n_frames}")
        require(self.nn_training in ("supervised", "ddpg", "both"),
                f"nn_training must be supervised, ddpg or both, got {self.nn_training!r}")


class _PerfectPrediction(Controller):
    """Not a controller: plays back the true future hold averages (the zero-order-hold floor)."""

    kind = "perfect-prediction"

    def __init__(self, targets: np.ndarray):
        super().__init__(targets.shape[1])
        self.targets, self.k = targets, 0

    def observe(self, measurement):
        self._check(measurement)
        c = self.targets[self.k] if self.k < len(self.targets) else np.zeros(self.n_modes)
        self.k += 1
        return c.copy()

    def reset(self):
        self.k = 0

    @property
    def state(self):
        return {"frame": np.array(self.k)}


def _progress(msg: str) -> None:
    print(f"[controllers] {msg}", file=sys.stderr, flush=True)


def _summary(res: LoopResult, timing: LoopTiming) -> dict:
    if res.diverged:
        return {"diverged": True, "notes": res.notes, "residual_pm": None, "residual_total_pm": None,
                "measurement_pm": None, "reaches_sigma10": False}
    band = res.band_rms(BAND_MIN_HZ, timing.nyquist)
    total = res.band_rms(BAND_MIN_HZ, 0.5 / timing.dt)
    from wavedriver_sim.physics.psd import band_integral, one_sided_psd

    f, pm = one_sided_psd(res.measurements[res.settle_frames:], timing.frame_period, axis=0)
    meas = np.sqrt(band_integral(f, pm, BAND_MIN_HZ, timing.nyquist))
    r = float(np.sqrt(np.mean(band**2)))
    return {"diverged": False, "residual_pm": 1e12 * r, "residual_total_pm": 1e12 * float(np.sqrt(np.mean(total**2))),
            "residual_per_mode_pm": (1e12 * band).tolist(), "measurement_pm": 1e12 * float(np.sqrt(np.mean(meas**2))),
            "reaches_sigma10": bool(r <= SIGMA_10_M)}


def run_study(cfg: StudyConfig, out_dir=None) -> tuple[dict, dict]:
    """Run the comparison; returns (JSON-ready report, PSD curves {name: (f, psd)} in Hz, m^2/Hz)."""
    t0 = time.perf_counter()
    rng = np.random.default_rng(cfg.seed)
    timing = LoopTiming(cfg.frame_period, cfg.subframes, cfg.latency)
    n_samples = cfg.n_frames * cfg.subframes
    noise_psd = float(budget.noise_psd(np.array([1.0]), cfg.mv, cfg.beta)[0]) * 1e-24  # pm^2/Hz -> m^2/Hz
    sigma_n = noise_rms_from_psd(noise_psd, cfg.frame_period)
    _progress(f"disturbances: {cfg.n_modes} modes x {cfg.n_frames} frames x 2 realisations; "
              f"noise {sigma_n * 1e12:.2f} pm per frame (mv={cfg.mv}, beta={cfg.beta})")
    draw_disturbance = partial(generate_modal_series, cfg.n_modes, n_samples, timing.dt, cfg.wfe_in, cfg.f0,
                               cfg.alpha, form="gui", f_min=BAND_MIN_HZ, f_max=5.0, rng=rng)
    d_train = draw_disturbance()
    d_test = draw_disturbance()
    noise_test = rng.standard_normal((cfg.n_frames, cfg.n_modes)) * sigma_n
    settle = 200
    report: dict = {"config": {**asdict(cfg), "nn_hidden": list(cfg.nn_hidden)},
                    "noise_rms_per_frame_pm": sigma_n * 1e12, "noise_psd_pm2_per_hz": noise_psd * 1e24,
                    "sigma10_pm": SIGMA_10_PM, "band_hz": [BAND_MIN_HZ, timing.nyquist], "controllers": {}}
    curves: dict = {}

    def evaluate(name: str, ctrl: Controller, extra: dict) -> None:
        _progress(f"evaluating {name}")
        ctrl.reset()
        res = simulate(ctrl, d_test, timing, noise=noise_test, settle_frames=settle)
        report["controllers"][name] = {**_summary(res, timing), **extra}
        if not res.diverged:
            curves[name] = res.psd()
        r = report["controllers"][name]["residual_pm"]
        _progress(f"  {name}: residual {'diverged' if r is None else f'{r:.1f} pm'}")

    ol = simulate(LeakyIntegrator(cfg.n_modes, 0.0, 1.0), d_test, timing, settle_frames=settle)
    curves["open loop"] = ol.psd()
    report["open_loop"] = _summary(ol, timing)

    params = budget.BudgetParams(ts=cfg.frame_period, tau=cfg.latency, wfe_in_pm=cfg.wfe_in * 1e12, f0=cfg.f0,
                                 alpha=cfg.alpha, mv=cfg.mv, beta=cfg.beta)
    _progress("integrator: 1D-budget optimum (grid)")
    opt1 = optimize_1d(params, cfg.n_modes, "grid")
    evaluate("integrator (1D-budget optimum)", opt1.controller(),
             {"gain": float(opt1.gain[0]), "leak": float(opt1.leak[0]),
              "budget_1d_prediction_pm": float(opt1.residual_rms[0] * 1e12)})
    _progress("integrator: time-domain optimum on the training realisation")
    opt_td = optimize_time_domain(d_train[: 6000 * cfg.subframes], timing, noise_rms=sigma_n, rng=rng,
                                  min_gain_margin=1.0, min_phase_margin_deg=0.0)
    integ = opt_td.controller()
    evaluate("integrator (time-domain optimum)", integ,
             {"gain": opt_td.gain.tolist(), "leak": opt_td.leak.tolist(), "refused_candidates": len(opt_td.refused),
              "budget_1d_prediction_pm": [float(budget.output_wfe_pm(params, g, lk))
                                          for g, lk in zip(opt_td.gain, opt_td.leak)]})

    _progress("LQG-AR(2): identification from the integrator's pseudo-open-loop telemetry")
    telemetry = simulate(integ, d_train, timing, noise_rms=sigma_n, rng=rng)
    lqg = LQGController.from_pseudo_open_loop(telemetry.pseudo_open_loop()[settle:], sigma_n**2, timing)
    evaluate("LQG-AR(2)", lqg, {"a1": lqg.model.a1.tolist(), "a2": lqg.model.a2.tolist(),
                                "excitation_rms_pm": (1e12 * np.sqrt(lqg.model.excitation_var)).tolist()})

    report["nn"] = _run_nn(cfg, timing, d_train, integ, sigma_n, rng, out_dir, evaluate)
    evaluate("perfect prediction (ZOH floor, not a controller)", _PerfectPrediction(zoh_average(d_test, timing)), {})

    main = [v["residual_pm"] for k, v in report["controllers"].items()
            if not k.startswith("perfect") and v["residual_pm"] is not None]
    report["finding"] = {
        "none_reaches_sigma10": all(not v["reaches_sigma10"] for k, v in report["controllers"].items()
                                    if not k.startswith("perfect")),
        "best_residual_pm": min(main), "worst_residual_pm": max(main),
        "spread_worst_over_best": max(main) / min(main),
        "paper": "none of the controllers reaches sigma_10; NN, optimal integrator and LQG perform the same",
    }
    report["fpga"] = _fpga_report(report["nn"].get("cpu_latency_s"))
    report["seconds"] = time.perf_counter() - t0
    return report, curves


def _run_nn(cfg, timing, d_train, behaviour, sigma_n, rng, out_dir, evaluate) -> dict:
    if not cfg.nn:
        return {"status": "skipped (--no-nn)"}
    try:
        from wavedriver_control.controllers import nn as nnmod
    except ModuleNotFoundError as exc:
        _progress(f"NN controllers skipped: PyTorch is not installed ({exc})")
        return {"status": f"skipped: PyTorch not installed ({exc})"}
    info: dict = {"status": "trained"}
    kinds = ["supervised", "ddpg"] if cfg.nn_training == "both" else [cfg.nn_training]
    conf = nnmod.NNTrainConfig(hidden=cfg.nn_hidden, epochs=cfg.nn_epochs, rounds=cfg.nn_rounds, seed=cfg.seed)
    for kind in kinds:
        _progress(f"NN ({kind}): training {conf.hidden} on {cfg.n_modes} modes x {cfg.n_frames} frames")
        train = nnmod.train_supervised if kind == "supervised" else nnmod.train_ddpg
        behaviour.reset()
        ctrl, log = train(d_train, timing, behaviour, noise_rms=sigma_n, rng=rng, config=conf)
        extra = {"train_seconds": log.seconds, "loss": log.loss, "dynamics_loss": log.dynamics_loss, "notes": log.notes}
        if out_dir is not None:
            path = f"{out_dir}/nn_{kind}.pt"
            ctrl.save(path)
            extra["weights"] = path
        evaluate(f"NN ({kind})", ctrl, extra)
        info["cpu_latency_s"] = nnmod.inference_latency_s(nnmod.NNController(1, n_history=conf.n_history,
                                                                            hidden=conf.hidden), 500)
    return info


def _rule4ml_report() -> dict:
    """rule4ml's predictions (the optional extra ``fpga``) for both readings of the paper's network at its settings,
    Latency strategy, every family; ``available`` False (with the reason) where rule4ml is not installed."""
    from wavedriver_control.controllers import rule4ml_estimate as r4

    if not r4.available():
        return {"available": False, "reason": f"rule4ml is not installed (optional extra '{r4.EXTRA}')"}
    s = r4.PAPER_SETTINGS
    readings = {name: r4.predict(layers, precision=s["precision"], board=s["board"],
                                 reuse_factor=r4.PAPER_REUSE_FACTOR, strategy="latency")
                for name, layers in (("node_counts", r4.PAPER_LAYERS), ("keras_layers", r4.PAPER_LAYERS_KERAS))}
    return {"available": True, "settings": {**s, "reuse_factor": r4.PAPER_REUSE_FACTOR, "strategy": "latency"},
            "paper": r4.PAPER_VALUES, **readings}


def _fpga_report(torch_latency_s) -> dict:
    from wavedriver_control.controllers import fpga

    paper_layers = fpga.PAPER_111["layers"]
    ours = [201, 256, 256, 1]
    return {
        "label": "analytic model (ours), not synthesis; paper numbers are a rule4ml estimate",
        "paper_111_node": fpga.PAPER_111,
        "ours_111_node_parallel": fpga.estimate(paper_layers, 16, 1).to_dict(),
        "ours_111_node_stream": fpga.estimate(paper_layers, 16, 1, style="stream").to_dict(),
        "ours_201_256_256_1_parallel_min_reuse": fpga.estimate(ours, 16, fpga.min_reuse_to_fit(ours) or 1).to_dict(),
        "cpu_latency_numpy_s": {"111_node": fpga.cpu_latency_numpy(paper_layers),
                                "201_256_256_1": fpga.cpu_latency_numpy(ours)},
        "cpu_latency_torch_observe_s": torch_latency_s,
        "rule4ml": _rule4ml_report(),
    }

"""Neural-network (MLP) controllers, trained by "perfect prediction" or DDPG-style through a learned model.

PyTorch is an optional extra: this module imports torch at the top and is only imported on
demand (``make_controller("nn", ...)``, the ``controllers`` study).

Architecture (paper, section "Reinforcement Learning"): an MLP with 2-3 hidden ReLU layers
(128, 256 or 1024 wide) whose input is the current WFS measurement, the previous
``n_history`` (100) measurements and the previous ``n_history`` commands of one mode, and
whose output is that mode's command.  The same network serves every mode (a batch of
modes per frame).  Inputs and output are divided by a fixed ``scale`` (m), the rms of the
pseudo-open-loop telemetry the network was trained on, so the network works in O(1) units.

Training (all in the time-domain loop of :mod:`wavedriver_control.model.loop_sim`):

* ``train_supervised`` ("perfect prediction"): the target of c_k is the true wavefront
  averaged over the zero-order hold of c_k (:func:`loop_sim.zoh_average`, a look-ahead only a
  simulation can do); mean-square regression.  States are collected first with a behaviour
  controller (e.g. the optimal integrator), then with the network itself in the loop
  (DAgger-style rounds), so it is trained on the measurements it will see.
* ``train_ddpg`` (after Nousiainen et al. 2022, model-based deterministic policy gradient):
  a dynamics network predicts the next measurement m_{k+1} from the state and a trial
  command; the policy is trained through the frozen dynamics network to minimise the
  predicted next measurement in mean square.  Only WFS telemetry is used (no true wavefront),
  so it could train on a real system.  Data are collected with exploration noise on the
  commands, first with the behaviour controller and then with the policy.

Seeded: network initialisation and minibatch order come from ``seed`` (torch's global RNG
is forked, not touched); loop noise from the numpy Generator passed in.
"""
from __future__ import annotations

import sys
import time
from dataclasses import asdict, dataclass, field

import numpy as np
import torch
from torch import nn

from wavedriver_control.controllers.base import Controller
from wavedriver_control.model.loop_sim import LoopResult, LoopTiming, simulate, zoh_average
from wavedriver_sim.errors import InputError, require


@dataclass
class NNTrainConfig:
    """Network and training hyper-parameters (sizes in nodes, lr per Adam step)."""

    hidden: tuple = (256, 256)
    n_history: int = 100
    epochs: int = 4
    batch_size: int = 512
    lr: float = 1e-3
    rounds: int = 2  # data-collection rounds (1 = behaviour data only)
    exploration: float = 0.5  # DDPG: command noise rms, in units of the telemetry scale
    seed: int = 0
    threads: int = 1
    max_samples: int = 200_000  # cap on the aggregated training set (random subset)

    def __post_init__(self):
        self.hidden = tuple(int(h) for h in self.hidden)
        require(1 <= len(self.hidden) <= 4 and all(1 <= h <= 4096 for h in self.hidden),
                f"hidden must be 1-4 layer widths in [1, 4096], got {self.hidden}")
        require(1 <= self.n_history <= 1000, f"n_history must be in [1, 1000], got {self.n_history}")
        require(self.epochs >= 1 and self.batch_size >= 1 and self.rounds >= 1,
                "epochs, batch_size and rounds must be >= 1")
        require(self.lr > 0 and self.exploration >= 0, "lr must be > 0 and exploration >= 0")


def build_mlp(n_in: int, hidden, seed: int) -> nn.Sequential:
    """MLP n_in -> hidden... -> 1 with ReLU, initialised from ``seed`` without touching torch's global RNG."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        layers, width = [], n_in
        for h in hidden:
            layers += [nn.Linear(width, h), nn.ReLU()]
            width = h
        layers.append(nn.Linear(width, 1))
        return nn.Sequential(*layers)


def input_size(n_history: int) -> int:
    """Current measurement + n_history past measurements + n_history past commands."""
    return 2 * n_history + 1


def loop_features(measurements: np.ndarray, commands: np.ndarray, n_history: int) -> np.ndarray:
    """Network inputs (n_frames - n_history, n_modes, 2 n_history + 1) for frames k >= n_history.

    Row k: [m_k, m_{k-1}, ..., m_{k-n}, c_{k-1}, ..., c_{k-n}] (m, unscaled), the same layout as
    :meth:`NNController.observe` builds.
    """
    m = np.asarray(measurements, dtype=float)
    c = np.asarray(commands, dtype=float)
    n = n_history
    require(m.shape == c.shape and m.shape[0] > n, f"need > n_history={n} frames of telemetry, got {m.shape}")
    wm = np.lib.stride_tricks.sliding_window_view(m, n + 1, axis=0)[:, :, ::-1]  # (F-n, modes, n+1)
    wc = np.lib.stride_tricks.sliding_window_view(c[:-1], n, axis=0)[:, :, ::-1]  # c_{k-1}..c_{k-n}
    return np.concatenate([wm, wc], axis=2)


class NNController(Controller):
    """MLP controller with per-mode circular buffers of the last measurements and commands."""

    kind = "nn"

    def __init__(self, n_modes: int, policy: nn.Module | None = None, *, scale: float = 1e-10,
                 n_history: int = 100, hidden=(256, 256), seed: int = 0, trained_for: LoopTiming | None = None):
        super().__init__(n_modes)
        self.trained_for = trained_for  # the loop timing the network learned (saved with the weights)
        require(scale > 0, f"scale must be > 0 m, got {scale}")
        self.n_history = int(n_history)
        self.hidden = tuple(int(h) for h in hidden)
        self.policy = build_mlp(input_size(self.n_history), self.hidden, seed) if policy is None else policy
        self.policy.eval()
        self.scale = float(scale)
        self.reset()

    def reset(self):
        self._meas = np.zeros((self.n_modes, self.n_history + 1))  # m_k, m_{k-1}, ...
        self._cmd = np.zeros((self.n_modes, self.n_history))  # c_{k-1}, c_{k-2}, ...

    def observe(self, measurement):
        m = self._check(measurement)
        self._meas[:, 1:] = self._meas[:, :-1]
        self._meas[:, 0] = m
        x = np.concatenate([self._meas, self._cmd], axis=1) / self.scale
        with torch.no_grad():
            c = self.policy(torch.as_tensor(x, dtype=torch.float32))[:, 0].double().numpy() * self.scale
        self._cmd[:, 1:] = self._cmd[:, :-1]
        self._cmd[:, 0] = c
        return c.copy()

    @property
    def state(self):
        return {"scale": np.array(self.scale), "n_history": np.array(self.n_history),
                "hidden": np.array(self.hidden), "measurement_buffer": self._meas.copy(),
                "command_buffer": self._cmd.copy()}

    def save(self, path) -> None:
        """Write the weights (state_dict) and the metadata needed to rebuild the controller."""
        timing = {} if self.trained_for is None else {
            "frame_period_s": self.trained_for.frame_period, "latency_s": self.trained_for.latency}
        torch.save({"state_dict": self.policy.state_dict(), "scale": self.scale,
                    "n_history": self.n_history, "hidden": list(self.hidden), **timing}, path)

    @classmethod
    def load(cls, path, n_modes: int) -> "NNController":
        blob = torch.load(path, weights_only=True)
        trained_for = (LoopTiming(frame_period=blob["frame_period_s"], latency=blob["latency_s"])
                       if "frame_period_s" in blob else None)
        ctrl = cls(n_modes, scale=blob["scale"], n_history=blob["n_history"], hidden=blob["hidden"],
                   trained_for=trained_for)
        ctrl.policy.load_state_dict(blob["state_dict"])
        ctrl.policy.eval()
        return ctrl


class _Explore(Controller):
    """Wraps a controller and adds white exploration noise (m rms) to its commands."""

    kind = "explore"

    def __init__(self, inner: Controller, noise_rms: float, rng: np.random.Generator):
        super().__init__(inner.n_modes)
        self.inner, self.noise_rms, self.rng = inner, noise_rms, rng

    def observe(self, measurement):
        return self.inner.observe(measurement) + self.noise_rms * self.rng.standard_normal(self.n_modes)

    def reset(self):
        self.inner.reset()

    @property
    def state(self):
        return self.inner.state


@dataclass
class TrainingLog:
    """Per-epoch mean training losses (scaled units^2) and wall time (s)."""

    loss: list = field(default_factory=list)
    dynamics_loss: list = field(default_factory=list)
    seconds: float = 0.0
    notes: list = field(default_factory=list)
    config: dict = field(default_factory=dict)


def _fit(model: nn.Module, loss_fn, tensors, config: NNTrainConfig, gen: torch.Generator, log_list, label):
    """Adam on minibatches; 10 % of the samples are held out and the best held-out epoch is kept."""
    opt = torch.optim.Adam(model.parameters(), lr=config.lr)
    n = tensors[0].shape[0]
    order = torch.randperm(n, generator=gen)
    n_val = max(1, n // 10)
    val, train = order[:n_val], order[n_val:]
    best = np.inf
    best_state: dict[str, torch.Tensor] | None = None
    for epoch in range(config.epochs):
        model.train()
        perm = train[torch.randperm(len(train), generator=gen)]
        total = 0.0
        for i in range(0, len(perm), config.batch_size):
            idx = perm[i:i + config.batch_size]
            loss = loss_fn(*(t[idx] for t in tensors))
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += loss.detach().item() * len(idx)
        model.eval()
        with torch.no_grad():
            held = float(loss_fn(*(t[val] for t in tensors)))
        log_list.append(total / len(perm))
        if held < best:
            best, best_state = held, {k: v.clone() for k, v in model.state_dict().items()}
        print(f"  {label} epoch {epoch + 1}/{config.epochs}: train loss {total / len(perm):.4g}, "
              f"held-out {held:.4g}", file=sys.stderr)
    if best_state is None:
        raise InputError(f"{label} training gave no finite held-out loss in {config.epochs} epochs "
                         f"(lr = {config.lr:g} too large?)")
    model.load_state_dict(best_state)
    model.eval()


def _subset(arrays, cap: int, rng: np.random.Generator):
    n = arrays[0].shape[0]
    if n <= cap:
        return arrays
    keep = rng.choice(n, cap, replace=False)
    return [a[keep] for a in arrays]


def _telemetry_scale(result: LoopResult) -> float:
    pol = result.pseudo_open_loop()
    return float(np.sqrt(np.mean(pol[np.isfinite(pol)] ** 2)))


def _start_training(disturbance, behaviour: Controller, config: "NNTrainConfig"):
    """Common set-up of both trainings: (start time, disturbance array, torch generator, history, log)."""
    torch.set_num_threads(config.threads)
    d = np.asarray(disturbance, dtype=float)
    _check_modes(behaviour, d)
    return (time.perf_counter(), d, torch.Generator().manual_seed(config.seed), config.n_history,
            TrainingLog(config=asdict(config)))


def train_supervised(disturbance: np.ndarray, timing: LoopTiming, behaviour: Controller, *,
                     noise_rms=0.0, rng: np.random.Generator, config: NNTrainConfig = NNTrainConfig()):
    """Perfect-prediction training; returns (NNController, TrainingLog). Disturbance (n_samples, n_modes) m."""
    t0, d, gen, n, log = _start_training(disturbance, behaviour, config)
    target = zoh_average(d, timing)  # (n_valid, n_modes)
    xs, ys = [], []
    ctrl = None
    for rnd in range(config.rounds):
        actor = behaviour if ctrl is None else ctrl
        actor.reset()
        print(f" perfect prediction, round {rnd + 1}/{config.rounds}: collecting with {actor.kind}", file=sys.stderr)
        res = simulate(actor, d, timing, noise_rms=noise_rms, rng=rng)
        if res.diverged:
            raise InputError(f"behaviour loop diverged in round {rnd + 1}; use a stable behaviour controller")
        if ctrl is None:
            ctrl = NNController(d.shape[1], scale=_telemetry_scale(res), n_history=n,
                                hidden=config.hidden, seed=config.seed, trained_for=timing)
        feats = loop_features(res.measurements, res.commands, n)  # frames n .. F-1
        k = np.arange(n, n + feats.shape[0])
        ok = k < target.shape[0]
        xs.append(feats[ok].reshape(-1, feats.shape[2]) / ctrl.scale)
        ys.append(target[k[ok]].reshape(-1, 1) / ctrl.scale)
        x, y = _subset([np.concatenate(xs), np.concatenate(ys)], config.max_samples, rng)
        tx, ty = torch.as_tensor(x, dtype=torch.float32), torch.as_tensor(y, dtype=torch.float32)
        _fit(ctrl.policy, lambda a, b: torch.mean((ctrl.policy(a) - b) ** 2), (tx, ty), config, gen,
             log.loss, "policy")
    log.seconds = time.perf_counter() - t0
    if ctrl is None:
        raise RuntimeError("no training round ran (NNTrainConfig requires rounds >= 1)")
    ctrl.reset()
    return ctrl, log


def train_ddpg(disturbance: np.ndarray, timing: LoopTiming, behaviour: Controller, *,
               noise_rms=0.0, rng: np.random.Generator, config: NNTrainConfig = NNTrainConfig()):
    """Model-based DDPG-style training from telemetry only; returns (NNController, TrainingLog)."""
    t0, d, gen, n, log = _start_training(disturbance, behaviour, config)
    dynamics = build_mlp(input_size(n) + 1, config.hidden, config.seed + 1)
    states, actions, nexts = [], [], []
    ctrl = None
    for rnd in range(config.rounds):
        actor = behaviour if ctrl is None else ctrl
        actor.reset()
        scale = ctrl.scale if ctrl is not None else None
        if scale is None:  # the first pass (no exploration) only fixes the telemetry scale
            scale = _telemetry_scale(simulate(actor, d, timing, noise_rms=noise_rms, rng=rng))
            actor.reset()
        print(f" DDPG, round {rnd + 1}/{config.rounds}: collecting with {actor.kind} + exploration", file=sys.stderr)
        res = simulate(_Explore(actor, config.exploration * scale, rng), d, timing, noise_rms=noise_rms, rng=rng)
        if res.diverged:
            if ctrl is None:
                raise InputError("exploration loop diverged with the behaviour controller; lower exploration")
            log.notes.append(f"round {rnd + 1}: the policy diverged in closed loop; kept the round-{rnd} policy")
            print(f" {log.notes[-1]}", file=sys.stderr)
            break
        if ctrl is None:
            ctrl = NNController(d.shape[1], scale=scale, n_history=n, hidden=config.hidden, seed=config.seed,
                                trained_for=timing)
        feats = loop_features(res.measurements, res.commands, n)[:-1]  # states k = n .. F-2
        k = np.arange(n, n + feats.shape[0])
        states.append(feats.reshape(-1, feats.shape[2]) / scale)
        actions.append(res.commands[k].reshape(-1, 1) / scale)
        nexts.append(res.measurements[k + 1].reshape(-1, 1) / scale)
        s, a, y = _subset([np.concatenate(states), np.concatenate(actions), np.concatenate(nexts)],
                          config.max_samples, rng)
        ts, ta, ty = (torch.as_tensor(v, dtype=torch.float32) for v in (s, a, y))
        _fit(dynamics, lambda si, ai, yi: torch.mean((dynamics(torch.cat([si, ai], 1)) - yi) ** 2),
             (ts, ta, ty), config, gen, log.dynamics_loss, "dynamics")
        for p in dynamics.parameters():
            p.requires_grad_(False)
        policy = ctrl.policy
        _fit(policy, lambda si: torch.mean(dynamics(torch.cat([si, policy(si)], 1)) ** 2),
             (ts,), config, gen, log.loss, "policy")
        for p in dynamics.parameters():
            p.requires_grad_(True)
    log.seconds = time.perf_counter() - t0
    if ctrl is None:
        raise RuntimeError("no training round ran (NNTrainConfig requires rounds >= 1)")
    ctrl.reset()
    return ctrl, log


def _check_modes(behaviour: Controller, d: np.ndarray) -> None:
    require(d.ndim == 2, f"disturbance must be (n_samples, n_modes), got shape {d.shape}")
    if behaviour.n_modes != d.shape[1]:
        raise InputError(f"behaviour controller has {behaviour.n_modes} modes, disturbance has {d.shape[1]}")


def inference_latency_s(ctrl: NNController, n_steps: int = 2000) -> float:
    """Median wall time (s) of one ``observe`` call (one frame, all of ctrl's modes) on this CPU."""
    rng = np.random.default_rng(0)
    m = rng.standard_normal((n_steps, ctrl.n_modes)) * ctrl.scale
    times = np.empty(n_steps)
    for i in range(n_steps):
        t = time.perf_counter()
        ctrl.observe(m[i])
        times[i] = time.perf_counter() - t
    ctrl.reset()
    return float(np.median(times))

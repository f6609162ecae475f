"""Offline analysis of a WaveDriver run: residual PSDs, integrated WFE, sigma_n, sigma_10 verdict.

Input: the arrays of a bag (:class:`wavedriver_sim.bag.read.Bag`); output: numbers and arrays for
plots.  No ROS, no plotting here.

Per loop, closed vs open loop:
- ``hbdm`` (``science`` when the scenario has no HBDM loop): /telescope/residual vs
  /telescope/disturbance, at the base frame rate;
- ``m1_metrology``: /telescope/m1_error vs the segment-mode part of /telescope/disturbance
  averaged over each M1 frame, at the M1 rate;
- ``pl_ttf`` (with an HBDM loop): the HBDM's tip/tilt/focus loop on its own frames,
  /telescope/ngs_residual (the residual averaged over each PL exposure) vs the tip/tilt/focus part
  of /telescope/disturbance averaged alike, at the PL rate.
Vectors are [segment modes (n_segment_modes) | Zernike tip, tilt, focus]; each loop is
analysed over all its modes and per group ("segment", "ttf").

Global piston convention: the segment-mode figures (and ``all``, which contains them) leave out the
global piston, the sum of every segment's piston.  No WFS senses it and it does not change the
image, but it is in the disturbance; it is projected out of the closed- and open-loop series
(:func:`split_global_piston`) and reported on its own (``LoopResult.global_piston``: its rms over
the pupil, m).  The projected group has one independent mode fewer (n_segment_modes - 1), so its
per-mode figures divide the variance sum by that count.  The figures with the piston kept are
reported beside them (``*_with_global_piston``).

WFE convention (the paper's, as for sigma_n and the 1D budget, which is per mode): one-sided
Hann PSD of each mode over the frame-index-ordered series (wavedriver_sim.physics.psd.one_sided_psd),
averaged over the group's modes, integrated from f_min to the loop's Nyquist frequency,
square root: a per-mode rms.  ``*_total`` adds the modes' variances instead (quadrature sum).
f_min is 1/(10 min), or 1/duration for a run shorter than 10 minutes (no lower bin exists).
sigma_n comes from the sensor topics (noisy minus noiseless reconstruction, psd.noise_sigma): the
LGS and PL WFSs for ``hbdm``, the laser metrology (/m1/measurement) for ``m1_metrology``.

Stroke (``Analysis.strokes``, :func:`stroke`): each corrector's segment-mode command (/hbdm/command, /m1/command)
as a position: rms over modes and frames (the mean included: what the mirror must reach), with the global
piston projected out as for the WFEs (and kept, ``*_with_global_piston``), the peak |command|, and its drift: the
rms over modes of each mode's least-squares slope (pm/s) and of its mean over the first and the last tenth of
the run; with the scenario's ``hbdm_stroke_pm`` > 0, the fraction of HBDM samples at that range.
"""
from __future__ import annotations

import json
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from wavedriver_sim.bag import etf as etf_
from wavedriver_sim.bag.read import (
    CODE_VERSION_KEY,
    MANIFEST_KEY,
    TELEMETRY_TYPE,
    Bag,
    BagReader,
    ModalStream,
    Telemetry,
)
from wavedriver_sim.code_version import code_version
from wavedriver_sim.errors import InputError
from wavedriver_sim.graph import manifest as graph_manifest
from wavedriver_sim.physics.conventions import BAND_MAX_HZ, BAND_MIN_HZ, MODES_PER_SEGMENT, N_TTF, SIGMA_10_M
from wavedriver_sim.physics.psd import (
    CONFIDENCE,
    BinnedPSD,
    band_integral,
    effective_series,
    noise_sigma,
    one_sided_psd,
    psd_ratio,
)

GLOBAL_PISTON_CONVENTION = (
    "segment-mode figures (and 'all') without the global piston (sum of the segment pistons, not sensed by any "
    "WFS, no effect on the image): projected out of closed and open loop, per-mode figures over "
    "n_segment_modes - 1 modes; the piston alone in 'global_piston' (rms over the pupil)")


SENSOR_OF_ROLE = {"lgs_measurement": "lgs_wfs", "pl_measurement": "pl_wfs", "m1_measurement": "m1_metrology"}


@dataclass(frozen=True)
class Topics:
    """The topics the analysis reads, by their manifest role (``/name`` relative to the graph's namespace; None
    where the run's graph has no such topic), and the namespace the bag's graph ran under ('' for none)."""

    open_loop: str | None
    closed_loop: str | None
    m1_error: str | None
    ngs_residual: str | None
    lgs_measurement: str | None
    pl_measurement: str | None
    m1_measurement: str | None
    hbdm_command: str | None
    m1_command: str | None
    namespace: str = ""
    hbdm_telemetry: str | None = None  # the LoopTelemetry topics of the commands' producers (the loops' gains)
    m1_telemetry: str | None = None

    def names(self) -> list[str]:
        """The topics' names in the bag (namespace included): what :func:`read_bag` should read."""
        return [self.namespace + getattr(self, role) for role in (*graph_manifest.ANALYSIS_ROLES, *TELEMETRY_ROLES)
                if getattr(self, role) is not None]


TELEMETRY_ROLES = ("hbdm_telemetry", "m1_telemetry")


def bag_manifest(custom_data: Mapping[str, str]) -> graph_manifest.Manifest:
    """The graph manifest of a bag's run: the one its recorder kept (``custom_data``), else the installed one
    (a bag written by other tools)."""
    text = custom_data.get(MANIFEST_KEY)
    return graph_manifest.parse(text, Path("<the bag's manifest>")) if text else graph_manifest.load()


def topics_of(custom_data: Mapping[str, str], recorded: Iterable[str]) -> Topics:
    """The analysis topics of a bag: from the graph manifest its recorder kept (``custom_data``), else the
    installed manifest (a bag written by other tools); the namespace from the recorder's metadata, else
    from where the closed-loop or M1-error topic is among the ``recorded`` topic names."""
    manifest = bag_manifest(custom_data)
    roles = {}
    for role in graph_manifest.ANALYSIS_ROLES:
        topic = manifest.role_topic(role)
        roles[role] = None if topic is None else "/" + topic.name
    for corrector in ("hbdm", "m1"):  # a loop's telemetry: the LoopTelemetry topic of its command's producer
        command = next((t for t in manifest.topics if t.applies == corrector), None)
        telemetry = None if command is None else next(
            (t for t in manifest.topics if t.msgtype == TELEMETRY_TYPE and set(t.producers) & set(command.producers)),
            None)
        roles[f"{corrector}_telemetry"] = None if telemetry is None else "/" + telemetry.name
    namespace = custom_data.get("wavedriver_namespace")
    if namespace is None:
        namespace = ""
        for name in recorded:
            for own in (roles["closed_loop"], roles["m1_error"]):
                if own is not None and name.endswith(own):
                    namespace = name[:-len(own)]
    return Topics(**roles, namespace="" if namespace == "/" else namespace.rstrip("/"))


def bag_topics(path) -> Topics:
    """:func:`topics_of` a bag on disk (reads its metadata and channel list only)."""
    reader = BagReader(path)
    return topics_of(reader.custom_data, reader.topics)


@dataclass(frozen=True)
class Band:
    """Integration band (Hz) of a series of n samples at interval dt; note says why f_min moved."""

    f_min: float
    f_max: float
    note: str | None


def analysis_band(n_samples: int, dt: float) -> Band:
    """[max(1/600 s, 1/duration), Nyquist] for n_samples at interval dt (s)."""
    duration = n_samples * dt
    f_max = 0.5 / dt
    if duration < 600.0:
        return Band(1.0 / duration, f_max,
                    f"run of {duration:g} s is shorter than 10 min: band starts at 1/duration = {1 / duration:.4g} Hz")
    return Band(BAND_MIN_HZ, f_max, None)


def block_average(x: np.ndarray, ratio: int) -> np.ndarray:
    """Mean over consecutive groups of ``ratio`` rows (an incomplete last group is dropped)."""
    n = (x.shape[0] // ratio) * ratio
    return x[:n].reshape(n // ratio, ratio, *x.shape[1:]).mean(axis=1)


def mode_groups(n_modes: int, n_segment_modes: int | None) -> dict[str, slice]:
    """Index ranges of the mode groups of a vector of n_modes: 'all', and 'segment'/'ttf' if known."""
    groups = {"all": slice(0, n_modes)}
    if n_segment_modes and 0 < n_segment_modes < n_modes:
        groups["segment"] = slice(0, n_segment_modes)
        groups["ttf"] = slice(n_segment_modes, n_modes)
    elif n_segment_modes == n_modes:
        groups["segment"] = slice(0, n_modes)
    return groups


def global_piston_direction(n_segment_modes: int) -> np.ndarray:
    """Unit vector (n_segment_modes,) of the global piston in segment-mode space.

    Equal weight on every segment's piston, 0 on tip/tilt: the segments have equal areas, so with
    pupil-rms-normalised modes the sum of the pistons is a uniform piston over the pupil.
    InputError if n_segment_modes is not 3 per segment.
    """
    if n_segment_modes < 2 * MODES_PER_SEGMENT or n_segment_modes % MODES_PER_SEGMENT:
        raise InputError(f"{n_segment_modes} segment modes is not {MODES_PER_SEGMENT} (piston, tip, tilt) "
                         "per segment for >= 2 segments: no global piston to project out")
    u = np.zeros(n_segment_modes)
    u[::MODES_PER_SEGMENT] = 1.0 / np.sqrt(n_segment_modes // MODES_PER_SEGMENT)
    return u


def split_global_piston(values: np.ndarray, n_segment_modes: int) -> tuple[np.ndarray, np.ndarray]:
    """(values with the global piston projected out of their first n_segment_modes columns, its coefficient).

    values: (n, m >= n_segment_modes) in m; the coefficient (n,) is the global piston's rms over
    the pupil (m), since the direction is a unit vector of unit-rms modes.
    """
    values = np.asarray(values, dtype=float)
    u = global_piston_direction(n_segment_modes)
    piston = values[:, :n_segment_modes] @ u
    out = values.copy()
    out[:, :n_segment_modes] -= piston[:, None] * u[None, :]
    return out, piston


def cumulative_wfe(f: np.ndarray, psd: np.ndarray, f_min: float) -> np.ndarray:
    """sqrt of the trapezoidal integral of psd from f_min up to each f (m rms; 0 below f_min)."""
    sel = f >= f_min * (1 - 1e-9)
    out = np.zeros_like(f, dtype=float)
    fs, ps = f[sel], psd[sel]
    cum = np.concatenate([[0.0], np.cumsum(0.5 * (ps[1:] + ps[:-1]) * np.diff(fs))])
    out[sel] = np.sqrt(cum)
    return out


def flat_level(wfe: float, band: Band) -> float:
    """The flat PSD (m^2/Hz) that integrates to wfe^2 over the band (e.g. the sigma_10 level)."""
    return wfe**2 / (band.f_max - band.f_min)


@dataclass(frozen=True)
class GroupResult:
    """One mode group of a loop: mode-averaged PSDs (m^2/Hz) and band-integrated WFEs (m rms)."""

    name: str
    n_modes: int
    f: np.ndarray
    closed_psd: np.ndarray
    open_psd: np.ndarray
    closed_wfe: float
    open_wfe: float
    closed_wfe_total: float
    open_wfe_total: float
    sigma_n: float | None = None
    closed_wfe_with_global_piston: float | None = None  # per-mode rms over all n_modes + 1 modes, piston kept
    open_wfe_with_global_piston: float | None = None
    # how many independent equally weighted modes the mode-averaged PSDs are worth, per frequency (their
    # confidence bands: physics.psd.effective_series); None: n_modes
    closed_series: np.ndarray | None = None
    open_series: np.ndarray | None = None

    def binned(self, band: "Band") -> tuple[BinnedPSD, BinnedPSD]:
        """(closed, open) PSDs averaged over log-spaced bins over the band, with their confidence bands
        (physics.psd.log_binned_psd; their band integrals are the WFEs above)."""
        n = float(self.n_modes)
        return etf_.binned_pair(self.f, self.closed_psd, self.open_psd, band.f_min, band.f_max,
                                n if self.closed_series is None else np.minimum(self.closed_series, n),
                                n if self.open_series is None else np.minimum(self.open_series, n))


@dataclass
class LoopResult:
    """Closed vs open loop for one loop; time: (n,) s; *_rms: per-frame rms over each group's modes (m)."""

    name: str
    closed_topic: str
    open_topic: str
    rate_hz: float
    band: Band
    n_frames: int
    groups: dict[str, GroupResult]
    time: np.ndarray
    closed_rms: dict[str, np.ndarray]
    open_rms: dict[str, np.ndarray]
    sigma_n: float | None = None
    sigma_n_source: str | None = None
    notes: list[str] = field(default_factory=list)
    global_piston: GroupResult | None = None  # the piston alone (1 mode), when it was projected out
    # group -> the requirement band's figures (m rms; :func:`requirement_band`), beside the loop's own band
    requirement_band: dict[str, dict] = field(default_factory=dict)

    @property
    def closed_wfe(self) -> float:
        return self.groups["all"].closed_wfe

    @property
    def open_wfe(self) -> float:
        return self.groups["all"].open_wfe

    @property
    def meets_sigma10(self) -> bool:
        return self.closed_wfe <= SIGMA_10_M


@dataclass(frozen=True)
class SensorResult:
    """Photon-noise figures of one WFS stream (m rms); f, mean_psd for plots."""

    topic: str
    rate_hz: float
    n_frames: int
    band: Band
    sigma_n: float
    sigma_n_total: float
    per_mode: np.ndarray
    groups: dict[str, float]
    f: np.ndarray
    mean_psd: np.ndarray


@dataclass(frozen=True)
class StrokeResult:
    """A corrector's segment-mode command as a position (m, s): see the module docstring."""

    topic: str
    rate_hz: float
    n_frames: int
    n_modes: int                  # independent modes (the global piston projected out)
    rms: float                    # over modes and frames, mean included, global piston projected out
    rms_with_global_piston: float | None
    peak: float                   # max |command| over modes and frames (piston kept: what one mode reaches)
    drift_rate: float             # rms over modes of the per-mode least-squares slope, m/s
    mean_first: float             # rms over modes of the mean over the first tenth of the run
    mean_last: float              # ... over the last tenth
    limit: float | None = None    # the range the scenario gives it (m), if any
    at_limit: float | None = None  # fraction of samples at the range


@dataclass
class Analysis:
    loops: dict[str, LoopResult]
    sensors: dict[str, SensorResult]
    scenario: dict | None
    notes: list[str]
    strokes: dict[str, StrokeResult] = field(default_factory=dict)
    etfs: dict[str, etf_.Etf] = field(default_factory=dict)  # "loop/group" -> measured (and modelled) ETF
    architecture: dict[str, str] = field(default_factory=dict)  # what the loops were, inferred from the bag
    run: dict = field(default_factory=dict)  # the code versions (recorder's, analysis'), --skip


def _band_variances(x: np.ndarray, dt: float, band: Band) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(f, PSD (n_f, m), band-integrated variance (m,)) of the columns of x."""
    f, p = one_sided_psd(x, dt, axis=0)
    return f, p, np.atleast_1d(band_integral(f, p, band.f_min, band.f_max))


def _group_result(name: str, sl: slice, closed: np.ndarray, open_: np.ndarray, dt: float, band: Band,
                  removed: int = 0) -> GroupResult:
    """Figures of columns ``sl``; ``removed``: directions projected out of them (fewer independent modes)."""
    f, pc, var_c = _band_variances(closed[:, sl], dt, band)
    _, po, var_o = _band_variances(open_[:, sl], dt, band)
    n = pc.shape[1] - removed
    return GroupResult(name=name, n_modes=n, f=f, closed_psd=pc.sum(axis=1) / n, open_psd=po.sum(axis=1) / n,
                       closed_wfe=float(np.sqrt(var_c.sum() / n)), open_wfe=float(np.sqrt(var_o.sum() / n)),
                       closed_wfe_total=float(np.sqrt(var_c.sum())), open_wfe_total=float(np.sqrt(var_o.sum())),
                       closed_series=effective_series(pc), open_series=effective_series(po))


def compare_loop(name: str, closed: np.ndarray, open_: np.ndarray, dt: float, groups: dict[str, slice],
                 *, closed_topic: str = "", open_topic: str = "", t0: float = 0.0,
                 n_segment_modes: int | None = None) -> LoopResult:
    """Closed (n, m) vs open (n, m) loop series in m at interval dt (s), per mode group.

    n_segment_modes: the first columns are that many segment modes (3 per segment): their global
    piston is projected out of every group that contains them and reported on its own (see the
    module docstring).  None: no projection.
    """
    closed, open_ = np.asarray(closed, float), np.asarray(open_, float)
    if closed.shape != open_.shape or closed.ndim != 2:
        raise InputError(f"{name}: closed {closed.shape} and open {open_.shape} loop series must be equal (n, m)")
    if closed.shape[0] < 4:
        raise InputError(f"{name}: need >= 4 frames for a PSD, got {closed.shape[0]}")
    band = analysis_band(closed.shape[0], dt)
    if n_segment_modes is None:
        res = {g: _group_result(g, sl, closed, open_, dt, band) for g, sl in groups.items()}
        piston_group, dof = None, {g: sl.stop - sl.start for g, sl in groups.items()}
        kept_c, kept_o = closed, open_
    else:
        kept_c, piston_c = split_global_piston(closed, n_segment_modes)
        kept_o, piston_o = split_global_piston(open_, n_segment_modes)
        has_piston = {g: sl.start == 0 and sl.stop >= n_segment_modes for g, sl in groups.items()}
        piston_group = _group_result("global_piston", slice(0, 1), piston_c[:, None], piston_o[:, None], dt, band)
        res = {}
        for g, sl in groups.items():
            gr = _group_result(g, sl, kept_c, kept_o, dt, band, removed=int(has_piston[g]))
            if has_piston[g]:  # an orthogonal projection: the piston's variance adds back to the group's sum
                n = gr.n_modes + 1
                gr = replace(gr, closed_wfe_with_global_piston=float(np.hypot(gr.closed_wfe_total,
                                                                              piston_group.closed_wfe) / np.sqrt(n)),
                             open_wfe_with_global_piston=float(np.hypot(gr.open_wfe_total,
                                                                        piston_group.open_wfe) / np.sqrt(n)))
            res[g] = gr
        dof = {g: sl.stop - sl.start - int(has_piston[g]) for g, sl in groups.items()}
    rms = lambda x: {g: np.sqrt(np.sum(x[:, sl] ** 2, axis=1) / dof[g]) for g, sl in groups.items()}  # noqa: E731
    return LoopResult(name=name, closed_topic=closed_topic, open_topic=open_topic, rate_hz=1.0 / dt, band=band,
                      n_frames=closed.shape[0], groups=res, time=t0 + dt * (np.arange(closed.shape[0]) + 1),
                      closed_rms=rms(kept_c), open_rms=rms(kept_o), notes=[band.note] if band.note else [],
                      global_piston=piston_group)


def _piston_modes(n_seg: int | None, n_modes: int, notes: list[str], loop: str) -> int | None:
    """n_seg when the loop's global piston can be projected out, else None (noted)."""
    if n_seg is None or n_seg > n_modes:
        notes.append(f"loop {loop}: segment modes unknown; the global piston is not projected out")
        return None
    try:
        global_piston_direction(n_seg)
    except InputError as exc:
        notes.append(f"loop {loop}: {exc}")
        return None
    return n_seg


def sensor_noise(stream: ModalStream, dt: float, groups: dict[str, slice]) -> SensorResult | None:
    """sigma_n of a WFS stream from its noisy and noiseless reconstructions (None without noiseless)."""
    if stream.noiseless is None or stream.n_frames < 4:
        return None
    band = analysis_band(stream.n_frames, dt)
    ns = noise_sigma(stream.values, stream.noiseless, dt, band.f_min, band.f_max)
    per_group = {g: float(np.sqrt(np.mean(ns.per_mode[sl] ** 2))) for g, sl in groups.items() if g != "all"}
    return SensorResult(topic=stream.topic, rate_hz=1.0 / dt, n_frames=stream.n_frames, band=band,
                        sigma_n=ns.sigma_n, sigma_n_total=ns.sigma_n_total, per_mode=ns.per_mode, groups=per_group,
                        f=ns.f, mean_psd=ns.mean_psd)


def _common_frames(a: ModalStream, b: ModalStream) -> tuple[np.ndarray, np.ndarray]:
    """Row indices of a and b on the frames both have."""
    _, ia, ib = np.intersect1d(a.frame, b.frame, assume_unique=True, return_indices=True)
    return ia, ib


def _rate(scenario: dict | None, key: str, stream: ModalStream | None, notes: list[str]) -> float | None:
    """Frame rate (Hz): the scenario's ``key``, else from the stream's stamps (noted)."""
    value = (scenario or {}).get(key)
    from_stamps = None
    if stream is not None and stream.n_frames >= 2:
        dstamp, dframe = np.diff(stream.stamp), np.diff(stream.frame)
        ok = dframe > 0
        if ok.any() and np.median(dstamp[ok] / dframe[ok]) > 0:
            from_stamps = 1.0 / float(np.median(dstamp[ok] / dframe[ok]))
    if value:
        value = float(value)
        if stream is not None and from_stamps is not None and abs(from_stamps / value - 1) > 0.01:
            notes.append(f"{stream.topic}: stamps give {from_stamps:.6g} Hz but scenario {key} = {value:g} Hz; "
                         "using the scenario")
        return value
    if stream is not None and from_stamps is not None:
        notes.append(f"{key} not in the scenario; {from_stamps:.6g} Hz from the {stream.topic} stamps")
    return from_stamps


def skip_start(stream: ModalStream, skip_s: float) -> ModalStream:
    """The stream without its frames stamped earlier than ``skip_s`` (s of simulated time)."""
    keep = stream.stamp > skip_s
    return replace(stream, frame=stream.frame[keep], stamp=stream.stamp[keep], values=stream.values[keep],
                   noiseless=None if stream.noiseless is None else stream.noiseless[keep])


def analyse(bag: Bag, skip_s: float = 0.0, topics: Topics | None = None, *, etfs: bool = True) -> Analysis:
    """Every loop and sensor the bag has data for; InputError if it has none.

    skip_s: leave out the first skip_s seconds (simulated) of every stream, e.g. the loops' start-up.
    topics: the topics by role (default: :func:`topics_of` the bag).
    etfs: also each loop's measured (and modelled) error transfer function (:func:`loop_etfs`).
    """
    sc, s, notes = bag.scenario, bag.streams, list(bag.notes)
    T = topics or topics_of(bag.custom_data, bag.topic_counts)
    # a role the graph has no topic for: a name no stream has
    DISTURBANCE, RESIDUAL, M1_ERROR, NGS_RESIDUAL = (name or f"<no {role} topic>" for role, name in (
        ("open_loop", T.open_loop), ("closed_loop", T.closed_loop), ("m1_error", T.m1_error),
        ("ngs_residual", T.ngs_residual)))
    LGS_WFS, PL_WFS, M1_METROLOGY, HBDM_COMMAND, M1_COMMAND = (name or f"<no {role} topic>" for role, name in (
        ("lgs_measurement", T.lgs_measurement), ("pl_measurement", T.pl_measurement),
        ("m1_measurement", T.m1_measurement), ("hbdm_command", T.hbdm_command), ("m1_command", T.m1_command)))
    ns = T.namespace
    if ns:  # a graph run under --namespace: its topics without the prefix
        s = {t[len(ns):]: st for t, st in s.items() if t.startswith(ns + "/")}
        notes.append(f"graph namespace {ns}")
    if skip_s < 0 or not np.isfinite(skip_s):
        raise InputError(f"skip must be >= 0 s, got {skip_s}")
    if skip_s > 0:
        s = {t: skip_start(st, skip_s) for t, st in s.items()}
        s = {t: st for t, st in s.items() if st.n_frames}
        notes.append(f"first {skip_s:g} s of every stream left out (--skip)")
    n_seg = (sc or {}).get("n_segment_modes")
    if n_seg is None and M1_ERROR in s:
        n_seg = s[M1_ERROR].n_modes
        notes.append(f"n_segment_modes not in the scenario; {n_seg} from {M1_ERROR}")
    hbdm_on = bool((sc or {}).get("hbdm", T.hbdm_command is not None and ns + T.hbdm_command in bag.topic_counts))
    loops: dict[str, LoopResult] = {}
    sensors: dict[str, SensorResult] = {}
    base_rate = _rate(sc, "base_rate_hz", s.get(RESIDUAL) or s.get(DISTURBANCE), notes)

    if RESIDUAL in s and DISTURBANCE in s and base_rate:
        res, dist = s[RESIDUAL], s[DISTURBANCE]
        ir, idist = _common_frames(res, dist)
        name = "hbdm" if hbdm_on else "science"
        try:
            loop = compare_loop(name, res.values[ir], dist.values[idist], 1.0 / base_rate,
                                mode_groups(res.n_modes, n_seg), closed_topic=RESIDUAL, open_topic=DISTURBANCE,
                                t0=float(res.frame[ir][0]) / base_rate if ir.size else 0.0,
                                n_segment_modes=_piston_modes(n_seg, res.n_modes, notes, name))
        except InputError as exc:
            notes.append(f"loop {name} not analysed: {exc}")
        else:
            if not hbdm_on:
                loop.notes.append("no HBDM loop in this run: the science-path residual after M1 correction only")
            loops[name] = loop

    m1_rate = _rate(sc, "m1_rate_hz", s.get(M1_ERROR), notes)
    if M1_ERROR in s and DISTURBANCE in s and m1_rate and base_rate:
        n_m1 = s[M1_ERROR].n_modes
        slow = _slow_loop("m1_metrology", s[M1_ERROR], s[DISTURBANCE], slice(0, n_m1), base_rate, m1_rate,
                          "segment modes", mode_groups(n_m1, n_seg), _piston_modes(n_seg, n_m1, notes, "m1_metrology"),
                          notes, DISTURBANCE)
        if slow is not None:
            loops["m1_metrology"] = slow

    pl_rate = _rate(sc, "pl_rate_hz", s.get(NGS_RESIDUAL), notes)
    if hbdm_on and NGS_RESIDUAL in s and DISTURBANCE in s and pl_rate and base_rate and n_seg:
        n_ttf = s[NGS_RESIDUAL].n_modes
        slow = _slow_loop("pl_ttf", s[NGS_RESIDUAL], s[DISTURBANCE], slice(n_seg, n_seg + n_ttf), base_rate, pl_rate,
                          "tip/tilt/focus", {"all": slice(0, n_ttf), "ttf": slice(0, n_ttf)}, None, notes,
                          DISTURBANCE)
        if slow is not None:
            slow.notes.append("the HBDM's tip/tilt/focus loop on its own frames: the residual averaged over each "
                              "PL exposure vs the disturbance averaged alike")
            loops["pl_ttf"] = slow

    for role, topic, key in (("lgs_measurement", LGS_WFS, "base_rate_hz"), ("pl_measurement", PL_WFS, "pl_rate_hz"),
                             ("m1_measurement", M1_METROLOGY, "m1_rate_hz")):
        if topic not in s:
            continue
        stream = s[topic]
        rate = base_rate if key == "base_rate_hz" else _rate(sc, key, stream, notes)
        if not rate:
            continue
        if topic == PL_WFS and stream.n_modes == N_TTF:
            groups = {"all": slice(0, N_TTF), "ttf": slice(0, N_TTF)}
        else:
            groups = mode_groups(stream.n_modes, n_seg)
        result = sensor_noise(stream, 1.0 / rate, groups)
        if result is None:
            notes.append(f"{topic}: no noiseless coefficients (or < 4 frames): sigma_n not measured")
            continue
        sensors[SENSOR_OF_ROLE[role]] = result

    if "pl_ttf" in loops and "pl_wfs" in sensors:
        _take_sigma(loops["pl_ttf"], sensors["pl_wfs"], PL_WFS, ("ttf",))
    m1, metrology = loops.get("m1_metrology"), sensors.get("m1_metrology")
    if m1 is not None:
        if metrology is not None:
            _take_sigma(m1, metrology, M1_METROLOGY, metrology.groups)
        else:
            m1.notes.append(f"sigma_n: no {M1_METROLOGY} noisy/noiseless pairs in the bag (an older recording?)")
    hb = loops.get("hbdm")
    if hb is not None:
        if "lgs_wfs" in sensors:
            _take_sigma(hb, sensors["lgs_wfs"], LGS_WFS, ("segment",))
        if "pl_wfs" in sensors:
            _take_sigma(hb, sensors["pl_wfs"], PL_WFS, ("ttf",), whole_loop=False)
    requirement_band(loops)
    strokes: dict[str, StrokeResult] = {}
    if n_seg:
        limit = float((sc or {}).get("hbdm_stroke_pm") or 0.0) * 1e-12
        for name, topic, rate, lim in (("hbdm", HBDM_COMMAND, base_rate, limit), ("m1", M1_COMMAND, m1_rate, None)):
            if topic in s and rate and (name != "hbdm" or hbdm_on):
                st = stroke(s[topic], n_seg, rate, lim)
                if st is not None:
                    strokes[name] = st
    if not loops and not sensors:
        raise InputError(f"bag {bag.path} has no data to analyse: need {RESIDUAL} + {DISTURBANCE}, {M1_ERROR}, "
                         f"or WFS measurements with noiseless coefficients (topics found: "
                         f"{', '.join(sorted(bag.topic_counts)) or 'none'})")
    analysis = Analysis(loops=loops, sensors=sensors, scenario=sc, notes=notes, strokes=strokes,
                        run={"code_version": bag.custom_data.get(CODE_VERSION_KEY),
                             "analysis_code_version": code_version(), "skip_s": skip_s})
    if etfs:
        telemetry = {t[len(ns):]: tel for t, tel in bag.telemetry.items() if t.startswith(ns + "/")} if ns else \
            dict(bag.telemetry)
        names = _Names(DISTURBANCE, RESIDUAL, M1_ERROR, NGS_RESIDUAL, LGS_WFS, PL_WFS, M1_METROLOGY, HBDM_COMMAND,
                       M1_COMMAND, T.hbdm_telemetry, T.m1_telemetry)
        loop_etfs(analysis, s, telemetry, names, base_rate, m1_rate, pl_rate, n_seg)
    return analysis


# ---------------------------------------------------------------------------------------------- the loops' ETFs
@dataclass(frozen=True)
class _Names:
    """The analysis topics as :func:`analyse` names them (a missing role: a name no stream has)."""

    disturbance: str
    residual: str
    m1_error: str
    ngs_residual: str
    lgs: str
    pl: str
    metrology: str
    hbdm_command: str
    m1_command: str
    hbdm_telemetry: str | None
    m1_telemetry: str | None


def _frame_means(stream: ModalStream, columns: slice, ratio: int, frames: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(mean of ``stream``'s ``columns`` over base frames k*ratio .. (k+1)*ratio - 1 for each slow frame k of
    ``frames`` that has all of them, those k's positions in ``frames``)."""
    want = frames[:, None] * ratio + np.arange(ratio)[None, :]
    pos = np.searchsorted(stream.frame, want)
    ok = np.all((pos < stream.n_frames) & (stream.frame[np.minimum(pos, stream.n_frames - 1)] == want), axis=1)
    rows = np.flatnonzero(ok)
    values = stream.values[pos[rows]][:, :, columns].mean(axis=1)
    return values, rows


def _common(a: ModalStream, b: ModalStream) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(frames both have, their rows in a, in b)."""
    frames, ia, ib = np.intersect1d(a.frame, b.frame, assume_unique=True, return_indices=True)
    return frames, ia, ib


def _flat_noise(sigma: float | None, band: Band) -> float | None:
    """The flat PSD (m^2/Hz) of white noise whose band integral is sigma^2."""
    return None if sigma is None else sigma**2 / (band.f_max - band.f_min)


def _ttf_rate(command: ModalStream | None, n_seg: int, base: float, pl_rate: float | None,
              have_pl: bool) -> tuple[float, str]:
    """The rate of the HBDM's tip/tilt/focus sub-loop (hbdm_loop.ttf_from_pl is not in the bag): the PL rate when
    its commands change only at the base frames closing a PL frame, else the base rate; and how it was decided."""
    if not (pl_rate and have_pl) or command is None or command.n_modes <= n_seg:
        return base, "tip/tilt/focus sub-loop at the base rate (no PL frames in the bag)"
    ratio = int(round(base / pl_rate))
    ttf = command.values[:, n_seg:]
    changed = np.any(np.diff(ttf, axis=0) != 0, axis=1) & (np.diff(command.frame) == 1)
    at = command.frame[1:][changed]
    if ratio > 1 and np.any((at + 1) % ratio != 0):
        return base, ("tip/tilt/focus sub-loop at the base rate: its commands change at frames that close no PL frame "
                      "(hbdm_loop.ttf_from_pl false)")
    return pl_rate, (f"tip/tilt/focus sub-loop at the PL rate {pl_rate:g} Hz: its commands change only at the frames "
                     "closing a PL frame (hbdm_loop.ttf_from_pl true)")


def _architecture(result: Analysis, s: dict[str, ModalStream], n: _Names, hbdm_seg: etf_.Controller | None,
                  m1: etf_.Controller | None, base: float | None, m1_rate: float | None,
                  n_seg: int) -> tuple[str | None, str | None]:
    """(M1 mode: 'off' | 'offload' | 'metrology' | None, HBDM compensation: 'split' | 'none' | None), inferred from
    the commands (the nodes' modes are not in the bag): which input the recorded integrator explains exactly."""
    arch = result.architecture
    mode = comp = None
    ratio = int(round(base / m1_rate)) if base and m1_rate else 0
    if n.m1_command in s:
        c = s[n.m1_command]
        if not np.any(c.values[:, :n_seg]):
            mode, arch["m1"] = "off", "M1 loop off: its commands are zero"
        elif m1 is not None and m1.gain is not None and m1.leak is not None and n.m1_error in s and n.residual in s \
                and ratio:
            frames, ic, ie = _common(c, s[n.m1_error])
            res, rows = _frame_means(s[n.residual], slice(0, n_seg), ratio, frames)
            fits = {"offload": etf_.integrator_fit(c.values[ic[rows], :n_seg], s[n.m1_error].values[ie[rows]] - res,
                                                   m1.gain, m1.leak)}
            if n.metrology in s:
                fm, icm, imm = _common(c, s[n.metrology])
                fits["metrology"] = etf_.integrator_fit(c.values[icm, :n_seg], s[n.metrology].values[imm, :n_seg],
                                                        m1.gain, m1.leak)
            mode = min(fits, key=lambda k: fits[k])
            arch["m1"] = (f"M1 loop in {mode} mode: its integrator explains its commands from "
                          + ("the HBDM's mean position (m1_error - residual)" if mode == "offload" else
                             "the metrology") + " to " + ", ".join(f"{k} {v:.2g}" for k, v in fits.items())
                          + " (rms mismatch / rms command)")
    if hbdm_seg is not None and hbdm_seg.gain is not None and hbdm_seg.leak is not None and n.hbdm_command in s \
            and n.lgs in s:
        h = s[n.hbdm_command]
        frames, ih, il = _common(h, s[n.lgs])
        cmd = h.values[ih, :n_seg]
        m1_effect = np.zeros_like(cmd)
        if mode not in (None, "off") and ratio:
            c = s[n.m1_command]
            j = (frames + 1) // ratio - 1  # the M1 frame whose command is in effect from this base frame on
            pos = np.searchsorted(c.frame, j)
            ok = (j >= 0) & (pos < c.n_frames) & (c.frame[np.minimum(pos, c.n_frames - 1)] == j)
            m1_effect[ok] = c.values[pos[ok], :n_seg]
        lgs = s[n.lgs].values[il, :n_seg]
        fits = {"none": etf_.integrator_fit(cmd, lgs, hbdm_seg.gain, hbdm_seg.leak)}
        if mode not in (None, "off"):
            fits["split"] = etf_.integrator_fit(cmd + m1_effect, lgs, hbdm_seg.gain, hbdm_seg.leak)
        comp = min(fits, key=lambda k: fits[k])
        arch["hbdm"] = (f"HBDM segment compensation {comp}: its integrator explains "
                        + ("its command plus the M1 command in effect (split)" if comp == "split" else
                           "its command") + " from the LGS WFS to " + ", ".join(f"{k} {v:.2g}" for k, v in fits.items())
                        + " (rms mismatch / rms command)")
    return mode, comp


def loop_etfs(result: Analysis, s: dict[str, ModalStream], telemetry: dict[str, Telemetry], n: _Names,
              base: float | None, m1_rate: float | None, pl_rate: float | None, n_seg: int | None) -> None:
    """Each loop's measured ETF per mode group into ``result.etfs`` (and its model, from the loop's telemetry and
    the scenario's tau_s, where a loop model is installed: wavedriver_sim.bag.etf), what the loops were in
    ``result.architecture`` (inferred from the commands).

    - ``hbdm/segment``: residual / disturbance at the base rate; with the split (or M1 off) the HBDM-alone loop's
      rejection of the disturbance, model: the HBDM segment loop's sampled form with the LGS WFS noise;
    - ``hbdm/ttf``: the tip/tilt/focus sub-loop seen at the base rate (its continuous form when it runs at the PL rate);
    - ``pl_ttf/ttf``: the same sub-loop on its own PL frames (sampled form, PL noise);
    - ``m1_metrology/segment``: the M1 loop's own ETF, its input over what it tracks: in offload mode the HBDM's mean
      position over each M1 frame (m1_error - residual) over the total correction (disturbance - residual), exact and
      noiseless; in metrology mode m1_error / disturbance with the metrology noise; the M1 error / disturbance ratio
      beside it in offload mode (what M1 removes of the disturbance);
    - ``science/segment`` (no HBDM): the M1 loop seen at the base rate (continuous form).
    The segment groups are without the global piston (the analysis' convention).
    """
    sc, loops, sensors = result.scenario or {}, result.loops, result.sensors
    notes = result.notes
    if not loops:
        return
    model = etf_.loop_model(notes)
    result.architecture["loop_model"] = model.entry_point if model is not None else "none installed"
    tau = sc.get("tau_s")
    if tau is None:
        notes.append("ETF models: no tau_s in the scenario; latency taken as 0")
    tau = float(tau or 0.0)
    hb_tel = telemetry.get(n.hbdm_telemetry) if n.hbdm_telemetry else None
    m1_tel = telemetry.get(n.m1_telemetry) if n.m1_telemetry else None
    hbdm_seg = hbdm_ttf = m1 = None
    ttf_rate = base
    if n_seg and base and hb_tel is not None:
        hbdm_seg = etf_.telemetry_controller("HBDM segment loop", hb_tel, slice(0, n_seg), base, tau, notes)
        ttf_rate, how = _ttf_rate(s.get(n.hbdm_command), n_seg, base, pl_rate, n.pl in s)
        result.architecture["hbdm_ttf"] = how
        hbdm_ttf = etf_.telemetry_controller("HBDM tip/tilt/focus loop", hb_tel, slice(n_seg, n_seg + N_TTF), ttf_rate,
                                             tau, notes)
    elif "hbdm" in loops:
        notes.append("ETF models: no HBDM loop telemetry in the bag (gains and leaks unknown)")
    if n_seg and m1_rate and m1_tel is not None:
        m1 = etf_.telemetry_controller("M1 loop", m1_tel, slice(0, n_seg), m1_rate, tau, notes)
    elif "m1_metrology" in loops:
        notes.append("ETF models: no M1 loop telemetry in the bag (gain and leak unknown)")
    mode, comp = _architecture(result, s, n, hbdm_seg, m1, base, m1_rate, n_seg or 0)

    def sigma(sensor: str, group: str) -> float | None:
        se = sensors.get(sensor)
        return None if se is None else se.groups.get(group)

    def add(key: str, lp: LoopResult, group: str, title: str, controller, form, noise_sigma=None, extra=None,
            gr: GroupResult | None = None, closed_label: str | None = None, open_label: str | None = None,
            etf_notes: tuple[str, ...] = (), series: tuple | None = None):
        gr = gr if gr is not None else lp.groups.get(group)
        if gr is None:
            return
        c_series, o_series = ((np.minimum(x, gr.n_modes) if x is not None else float(gr.n_modes))
                              for x in (gr.closed_series, gr.open_series))
        e = etf_.measure_etf(lp.name, group, title, gr.f, gr.closed_psd, gr.open_psd, lp.band.f_min, lp.band.f_max,
                             sample_rate_hz=lp.rate_hz, n_modes=gr.n_modes,
                             closed_label=closed_label or lp.closed_topic, open_label=open_label or lp.open_topic,
                             closed_series=c_series, open_series=o_series,
                             controller=controller, form=form, model=model,
                             noise_psd=_flat_noise(noise_sigma, lp.band), notes=list(etf_notes), series=series)
        if group == "segment" and lp.global_piston is not None:
            e.notes.append("without the global piston (the analysis' convention: not sensed, projected out)")
        if controller is None:
            e.notes.append("no model: the loop's gain and leak are not in the bag")
        for label, pair in (extra or {}).items():
            closed_b, open_b = pair.binned(lp.band) if isinstance(pair, GroupResult) else pair
            e.extra[label] = psd_ratio(closed_b, open_b)
        result.etfs[key] = e

    def form_for(controller: etf_.Controller | None, sample_rate: float) -> str | None:
        if controller is None:
            return None
        return "sampled" if abs(controller.rate_hz / sample_rate - 1.0) < 1e-9 else "continuous"

    hb = loops.get("hbdm")
    if hb is not None:
        cascade = () if mode in (None, "off") or comp == "split" else (
            "the M1 loop runs in front of the HBDM without the split: residual / disturbance is the pair's rejection; "
            "the model is the HBDM alone",)
        add("hbdm/segment", hb, "segment", f"HBDM segment loop, {hb.rate_hz:g} Hz: residual / disturbance", hbdm_seg,
            form_for(hbdm_seg, hb.rate_hz), sigma("lgs_wfs", "segment"),
            series=_series(s.get(n.residual), s.get(n.disturbance), s.get(n.lgs), slice(0, n_seg or 0), n_seg)
            if n_seg else None, etf_notes=cascade + (
                ("with the split the residual is the HBDM-alone loop's whatever M1 does (docs/two_stage.md)",)
                if comp == "split" else ()))
        ttf_form = form_for(hbdm_ttf, hb.rate_hz)
        add("hbdm/ttf", hb, "ttf", (f"HBDM tip/tilt/focus loop ({ttf_rate or 0:g} Hz) seen at {hb.rate_hz:g} Hz"
                                    if ttf_form == "continuous" else f"HBDM tip/tilt/focus loop, {hb.rate_hz:g} Hz")
            + ": residual / disturbance", hbdm_ttf, ttf_form,
            sigma("lgs_wfs", "ttf") if ttf_form == "sampled" else None,
            series=_series(s.get(n.residual), s.get(n.disturbance), s.get(n.lgs), slice(n_seg, n_seg + N_TTF), None)
            if n_seg and ttf_form == "sampled" else None,
            etf_notes=("the loop is slower than the series: the model is its continuous form (no aliasing, no noise "
                       "term); the pl_ttf ETF is the same loop on its own frames",) if ttf_form == "continuous" else ())
    m1_loop = loops.get("m1_metrology")
    if m1_loop is not None:
        if mode == "off":
            m1_loop.notes.append("M1 loop off (its commands are zero): no ETF")
        elif mode == "offload" and base and m1_rate:
            own_series = _m1_own_loop(s, n, base, m1_rate, n_seg or 0, m1_loop)
            if own_series is not None:
                own, e_own, u_own = own_series
                add("m1_metrology/segment", own, "segment",
                    f"M1 loop, {m1_rate:g} Hz, offload: its own input over what it tracks", m1,
                    form_for(m1, own.rate_hz), None, extra={"M1 error / disturbance (what M1 removes of it)":
                                                            m1_loop.groups["segment"]}
                    if "segment" in m1_loop.groups else None,
                    series=(e_own, u_own, e_own, None),
                    etf_notes=("M1 integrates the HBDM's mean position over each M1 frame, which is the total "
                               "correction it tracks minus its own position: the exact frame-level loop, no sensor "
                               "noise in it",))
        else:
            ratio = int(round(base / m1_rate)) if base and m1_rate else 0
            add("m1_metrology/segment", m1_loop, "segment", f"M1 loop, {m1_rate or 0:g} Hz, metrology: M1 error / "
                "disturbance", m1, form_for(m1, m1_loop.rate_hz), sigma("m1_metrology", "segment"),
                series=_slow_series(s.get(n.m1_error), s.get(n.disturbance), s.get(n.metrology), slice(0, n_seg or 0),
                                    ratio, n_seg) if ratio and n_seg else None,
                etf_notes=() if mode == "metrology" else ("M1 mode not inferred (no telemetry): read as metrology",))
    pl = loops.get("pl_ttf")
    if pl is not None:
        pl_ratio = int(round(base / pl.rate_hz)) if base else 0
        add("pl_ttf/ttf", pl, "ttf", f"HBDM tip/tilt/focus loop on its PL frames, {pl.rate_hz:g} Hz", hbdm_ttf,
            form_for(hbdm_ttf, pl.rate_hz), sigma("pl_wfs", "ttf"),
            series=_slow_series(s.get(n.ngs_residual), s.get(n.disturbance), s.get(n.pl), slice(n_seg, n_seg + N_TTF),
                                pl_ratio, None) if n_seg and pl_ratio else None)
    sci = loops.get("science")
    if sci is not None:
        add("science/segment", sci, "segment", f"M1 loop seen at {sci.rate_hz:g} Hz: residual / disturbance", m1,
            form_for(m1, sci.rate_hz), None, etf_notes=("the M1 loop is slower than the series: the model is its "
                                                         "continuous form",) if m1 is not None else ())


def _consecutive(frames: np.ndarray) -> bool:
    return frames.size >= 4 and bool(np.all(np.diff(frames) == 1))


def _project(arrays, n_seg: int | None):
    """Each array with the global piston projected out of its first n_seg columns (None: unchanged)."""
    return tuple(x if x is None or n_seg is None else split_global_piston(x, n_seg)[0] for x in arrays)


def _sensor_parts(sensor: ModalStream, rows: np.ndarray, columns: slice) -> tuple[np.ndarray, np.ndarray | None]:
    """(the sensor's measurement, its photon noise: noisy - noiseless, None without noiseless) on ``rows``."""
    meas = sensor.values[rows][:, columns]
    noise = None if sensor.noiseless is None else meas - sensor.noiseless[rows][:, columns]
    return meas, noise


def _series(closed: ModalStream | None, open_: ModalStream | None, sensor: ModalStream | None, columns: slice,
            n_seg: int | None) -> tuple | None:
    """(closed, open, measurement, photon noise) of a base-rate loop on the frames all three have (consecutive;
    None otherwise), the global piston projected out when n_seg is given."""
    if closed is None or open_ is None or sensor is None or sensor.n_modes < columns.stop:
        return None
    frames = np.intersect1d(np.intersect1d(closed.frame, open_.frame), sensor.frame)
    if not _consecutive(frames):
        return None
    rc, ro, rs = (np.searchsorted(x.frame, frames) for x in (closed, open_, sensor))
    meas, noise = _sensor_parts(sensor, rs, columns)
    return _project((closed.values[rc][:, columns], open_.values[ro][:, columns], meas, noise), n_seg)


def _slow_series(closed: ModalStream | None, dist: ModalStream | None, sensor: ModalStream | None, columns: slice,
                 ratio: int, n_seg: int | None) -> tuple | None:
    """As :func:`_series` for a loop at 1/ratio of the base rate: its error stream (all its columns) against the
    disturbance's ``columns`` averaged over each of its frames, and its sensor (first columns)."""
    if closed is None or dist is None or sensor is None:
        return None
    frames = np.intersect1d(closed.frame, sensor.frame)
    open_, rows = _frame_means(dist, columns, ratio, frames)
    frames = frames[rows]
    width = columns.stop - columns.start
    if not _consecutive(frames) or closed.n_modes != width or sensor.n_modes < width:
        return None
    rc, rs = (np.searchsorted(x.frame, frames) for x in (closed, sensor))
    meas, noise = _sensor_parts(sensor, rs, slice(0, width))
    return _project((closed.values[rc], open_, meas, noise), n_seg)


def _m1_own_loop(s: dict[str, ModalStream], n: _Names, base: float, m1_rate: float, n_seg: int,
                 m1_loop: LoopResult) -> tuple[LoopResult, np.ndarray, np.ndarray] | None:
    """The offloading M1 loop's own error and input at its rate: (m1_error - residual, disturbance - residual),
    the residual and disturbance averaged over each M1 frame (the HBDM's mean position and the total correction);
    the loop's figures and the two series (global piston projected out)."""
    if n.residual not in s or n.disturbance not in s or n.m1_error not in s or not n_seg:
        return None
    ratio = int(round(base / m1_rate))
    err = s[n.m1_error]
    res, rows = _frame_means(s[n.residual], slice(0, n_seg), ratio, err.frame)
    dist, rows_d = _frame_means(s[n.disturbance], slice(0, n_seg), ratio, err.frame[rows])
    res, rows = res[rows_d], rows[rows_d]
    if rows.size < 4 or not np.array_equal(np.diff(err.frame[rows]), np.ones(rows.size - 1, dtype=int)):
        m1_loop.notes.append("M1 own ETF: the M1, residual and disturbance frames do not line up; not measured")
        return None
    e, u = err.values[rows] - res, dist - res
    try:
        lp = compare_loop("m1_metrology", e, u, 1.0 / m1_rate, mode_groups(n_seg, n_seg),
                          closed_topic=f"{n.m1_error} - {n.residual} (M1-frame mean): the HBDM's mean position",
                          open_topic=f"{n.disturbance} - {n.residual} (M1-frame means): the total correction",
                          n_segment_modes=n_seg)
        e_p, u_p = _project((e, u), n_seg)
        return lp, e_p, u_p
    except InputError as exc:
        m1_loop.notes.append(f"M1 own ETF not measured: {exc}")
        return None


CORRECTS_NOTHING = 0.02  # a closed/open ratio within this of 1: the loop corrects nothing at this input


def requirement_band(loops: dict[str, LoopResult]) -> None:
    """Each loop's figures over the requirement band [f_min, BAND_MAX_HZ] beside its own [f_min, Nyquist], and a
    note for each group whose closed/open ratio (own band) is within CORRECTS_NOTHING of 1.

    A loop whose Nyquist frequency is below BAND_MAX_HZ (the 1 Hz tip/tilt/focus loop) has no frames there: its
    requirement-band figures come from the base-rate residual of the same modes (the ``hbdm`` loop's group)."""
    for name, lp in loops.items():
        for g, gr in lp.groups.items():
            only_group = g == "all" and len(lp.groups) == 2  # 'all' is then its one group again
            if not only_group and gr.open_wfe > 0 and abs(gr.closed_wfe / gr.open_wfe - 1.0) <= CORRECTS_NOTHING:
                lp.notes.append(f"{g}: closed/open {gr.closed_wfe / gr.open_wfe:.3f} over its band (to "
                                f"{lp.band.f_max:.3g} Hz): the loop corrects nothing at this input")
            source, base = lp, gr
            if lp.band.f_max < BAND_MAX_HZ * (1 - 1e-9):
                other = next((o for o in loops.values() if o is not lp and g in o.groups
                              and o.band.f_max >= BAND_MAX_HZ * (1 - 1e-9) and o.groups[g].n_modes == gr.n_modes), None)
                if other is None:
                    continue
                source, base = other, other.groups[g]
            f_max = min(BAND_MAX_HZ, source.band.f_max)
            closed = float(np.sqrt(band_integral(base.f, base.closed_psd, source.band.f_min, f_max)))
            open_ = float(np.sqrt(band_integral(base.f, base.open_psd, source.band.f_min, f_max)))
            lp.requirement_band[g] = {"f_min_hz": source.band.f_min, "f_max_hz": f_max, "closed_wfe": closed,
                                      "open_wfe": open_, "from": source.closed_topic}


def _slow_loop(name: str, closed: ModalStream, dist: ModalStream, columns: slice, base_rate: float, rate: float,
               what: str, groups: dict[str, slice], n_segment_modes: int | None,
               notes: list[str], open_name: str) -> LoopResult | None:
    """A loop slower than the base rate: its error stream vs the disturbance's ``columns`` averaged over its frames.

    Frame k of the loop averages base frames k*ratio .. (k+1)*ratio - 1 (only complete ones are used).
    None (noted) when the rates do not divide or the series is too short.
    """
    ratio_f = base_rate / rate
    if abs(ratio_f - round(ratio_f)) > 1e-9 or round(ratio_f) < 1:
        notes.append(f"loop {name} not analysed: base rate {base_rate:g} Hz is not a multiple of its rate {rate:g} Hz")
        return None
    ratio = int(round(ratio_f))
    # align on whole loop frames: base frame f belongs to loop frame f // ratio
    first = -(-int(dist.frame[0]) // ratio) * ratio if dist.n_frames else 0
    rows = dist.frame >= first
    if not np.array_equal(dist.frame[rows], np.arange(first, first + rows.sum())):
        notes.append(f"{open_name} frames are not consecutive; the {name} open loop is approximate")
    open_blocks = block_average(dist.values[rows, columns], ratio)
    index = closed.frame - first // ratio
    sel = (index >= 0) & (index < open_blocks.shape[0])
    k = index[sel]
    try:
        return compare_loop(name, closed.values[sel], open_blocks[k], 1.0 / rate, groups, closed_topic=closed.topic,
                            open_topic=f"{open_name} ({what}, mean over {ratio} frames)",
                            t0=float(closed.frame[sel][0]) / rate if k.size else 0.0, n_segment_modes=n_segment_modes)
    except InputError as exc:
        notes.append(f"loop {name} not analysed: {exc}")
        return None


def stroke(stream: ModalStream, n_seg: int, rate_hz: float, limit: float | None = None) -> StrokeResult | None:
    """Stroke figures of a corrector's command stream over its first ``n_seg`` (segment) modes; None if too short."""
    if stream.n_frames < 10 or stream.n_modes < n_seg:
        return None
    x = np.asarray(stream.values[:, :n_seg], dtype=float)
    try:
        kept, _ = split_global_piston(x, n_seg)
        dof, with_piston = n_seg - 1, float(np.sqrt(np.mean(x**2)))
    except InputError:
        kept, dof, with_piston = x, n_seg, None
    t = stream.frame / rate_hz
    slope = np.polyfit(t - t.mean(), kept, 1)[0]  # (n_modes,) m/s
    tenth = max(1, stream.n_frames // 10)
    at = None
    if limit:
        at = float(np.mean(np.abs(x) >= limit * (1 - 1e-9)))
    return StrokeResult(topic=stream.topic, rate_hz=rate_hz, n_frames=stream.n_frames, n_modes=dof,
                        rms=float(np.sqrt(np.sum(kept**2) / (stream.n_frames * dof))),
                        rms_with_global_piston=with_piston, peak=float(np.max(np.abs(x))),
                        drift_rate=float(np.sqrt(np.sum(slope**2) / dof)),
                        mean_first=float(np.sqrt(np.sum(kept[:tenth].mean(axis=0) ** 2) / dof)),
                        mean_last=float(np.sqrt(np.sum(kept[-tenth:].mean(axis=0) ** 2) / dof)),
                        limit=limit or None, at_limit=at)


def _take_sigma(loop: LoopResult, sensor: SensorResult, topic: str, groups, whole_loop: bool = True) -> None:
    """Give ``loop`` the sensor's sigma_n: the loop's own (unless not ``whole_loop``) and each named group's."""
    if whole_loop:
        loop.sigma_n, loop.sigma_n_source = sensor.sigma_n, topic
    for name in groups:
        if name in loop.groups and name in sensor.groups:
            loop.groups[name] = _with_sigma(loop.groups[name], sensor.groups[name])


def _with_sigma(g: GroupResult, sigma: float) -> GroupResult:
    return replace(g, sigma_n=sigma)


def _pm(x: float | None) -> float | None:
    return None if x is None else round(float(x) * 1e12, 4)


PM2 = 1e24  # m^2/Hz -> pm^2/Hz


def json_text(doc, indent: int = 2) -> str:
    """``doc`` as JSON indented like json.dumps(indent=...), but every list of numbers (or None) on one line."""
    def enc(x, level: int) -> str:
        pad, inner = " " * (indent * level), " " * (indent * (level + 1))
        if isinstance(x, dict):
            if not x:
                return "{}"
            items = (f"{inner}{json.dumps(str(k))}: {enc(v, level + 1)}" for k, v in x.items())
            return "{\n" + ",\n".join(items) + f"\n{pad}}}"
        if isinstance(x, (list, tuple)):
            if all(v is None or isinstance(v, (bool, int, float)) for v in x):
                return json.dumps(list(x), default=float)
            return "[\n" + ",\n".join(f"{inner}{enc(v, level + 1)}" for v in x) + f"\n{pad}]"
        return json.dumps(x, default=float)
    return enc(doc, 0) + "\n"


def _sig(values, digits: int = 5) -> list[float | None]:
    """Values rounded to ``digits`` significant digits (None for NaN/inf): compact JSON arrays."""
    return [float(f"{v:.{digits}g}") if np.isfinite(v) else None for v in np.asarray(values, dtype=float)]


def psd_summary(result: Analysis) -> dict:
    """Every loop's mode-averaged PSDs per group (and the global piston), pm^2/Hz, over its band: the raw Hann
    periodograms (what the WFEs integrate) and the log-binned ones the figures show, with their confidence bands
    (physics.psd.log_binned_psd)."""
    out: dict = {}
    for name, lp in result.loops.items():
        groups = {g: gr for g, gr in lp.groups.items() if g != "all" or len(lp.groups) == 1}
        if lp.global_piston is not None:
            groups["global_piston"] = lp.global_piston
        loop: dict = {"f_min_hz": lp.band.f_min, "f_max_hz": lp.band.f_max, "groups": {}}
        for g, gr in groups.items():
            sel = (gr.f >= lp.band.f_min * (1 - 1e-9)) & (gr.f <= lp.band.f_max * (1 + 1e-9))
            cb, ob = gr.binned(lp.band)
            loop["groups"][g] = {
                "n_modes": gr.n_modes,
                "raw": {"f_hz": _sig(gr.f[sel], 8), "closed": _sig(PM2 * gr.closed_psd[sel]),
                        "open": _sig(PM2 * gr.open_psd[sel])},
                "binned": {"f_hz": _sig(cb.f, 6), "f_lo_hz": _sig(cb.f_lo, 6), "f_hi_hz": _sig(cb.f_hi, 6),
                           "n_raw": [int(v) for v in cb.n_raw],
                           **{f"{kind}{suffix}": _sig(PM2 * getattr(b, attr))
                              for kind, b in (("closed", cb), ("open", ob))
                              for suffix, attr in (("", "psd"), ("_lower", "lower"), ("_upper", "upper"))},
                           "dof_closed": _sig(cb.dof, 4), "dof_open": _sig(ob.dof, 4)}}
        out[name] = loop
    return {"unit": "pm^2/Hz, one-sided, mode-averaged (per mode)", "confidence": CONFIDENCE,
            "bins_per_decade": etf_.BINS_PER_DECADE,
            "definition": "raw: the Hann periodogram over the band; binned: its trapezoid-weighted mean over "
                          "log-spaced bins (the same band integral), band: the chi^2 interval of the bin's mean PSD "
                          "(wavedriver_sim.physics.psd.log_binned_psd)", "loops": out}


def summary(result: Analysis, bag_path: str = "", *, psd: bool = False, etf_curves: bool = True) -> dict:
    """JSON-ready summary, pm at this edge (*_pm); the loops' ETFs (measured and modelled: their bandwidths and
    peaks, with ``etf_curves`` both curves) and, with ``psd``, every loop's raw and binned PSDs
    (:func:`psd_summary`: large for a 10-minute run)."""
    loops = {}
    for name, lp in result.loops.items():
        loops[name] = {
            "closed_loop_wfe_pm": _pm(lp.closed_wfe), "open_loop_wfe_pm": _pm(lp.open_wfe),
            "closed_loop_wfe_total_pm": _pm(lp.groups["all"].closed_wfe_total),
            "open_loop_wfe_total_pm": _pm(lp.groups["all"].open_wfe_total),
            "rejection": round(lp.closed_wfe / lp.open_wfe, 6) if lp.open_wfe > 0 else None,
            "sigma_n_pm": _pm(lp.sigma_n), "sigma_n_source": lp.sigma_n_source,
            "meets_sigma10": lp.meets_sigma10,
            "closed_topic": lp.closed_topic, "open_topic": lp.open_topic,
            "rate_hz": lp.rate_hz, "n_frames": lp.n_frames, "duration_s": lp.n_frames / lp.rate_hz,
            "f_min_hz": lp.band.f_min, "f_max_hz": lp.band.f_max,
            "groups": {g: {"n_modes": gr.n_modes, "closed_loop_wfe_pm": _pm(gr.closed_wfe),
                           "open_loop_wfe_pm": _pm(gr.open_wfe), "closed_loop_wfe_total_pm": _pm(gr.closed_wfe_total),
                           "open_loop_wfe_total_pm": _pm(gr.open_wfe_total), "sigma_n_pm": _pm(gr.sigma_n),
                           "meets_sigma10": gr.closed_wfe <= SIGMA_10_M,
                           "closed_loop_wfe_with_global_piston_pm": _pm(gr.closed_wfe_with_global_piston),
                           "open_loop_wfe_with_global_piston_pm": _pm(gr.open_wfe_with_global_piston)}
                       for g, gr in lp.groups.items() if g != "all"},
            "closed_loop_wfe_with_global_piston_pm": _pm(lp.groups["all"].closed_wfe_with_global_piston),
            "open_loop_wfe_with_global_piston_pm": _pm(lp.groups["all"].open_wfe_with_global_piston),
            "global_piston_removed": lp.global_piston is not None,
            "global_piston": None if lp.global_piston is None else {
                "closed_loop_pm": _pm(lp.global_piston.closed_wfe), "open_loop_pm": _pm(lp.global_piston.open_wfe),
                "unit": "pm rms over the pupil"},
            "requirement_band": {g: {"closed_loop_wfe_pm": _pm(r["closed_wfe"]), "open_loop_wfe_pm": _pm(r["open_wfe"]),
                                     "f_min_hz": r["f_min_hz"], "f_max_hz": r["f_max_hz"], "from": r["from"]}
                                 for g, r in lp.requirement_band.items()},
            "notes": lp.notes,
        }
    sensors = {name: {"topic": se.topic, "sigma_n_pm": _pm(se.sigma_n), "sigma_n_total_pm": _pm(se.sigma_n_total),
                      "groups_sigma_n_pm": {g: _pm(v) for g, v in se.groups.items()}, "rate_hz": se.rate_hz,
                      "n_frames": se.n_frames, "n_modes": int(se.per_mode.size),
                      "f_min_hz": se.band.f_min, "f_max_hz": se.band.f_max}
               for name, se in result.sensors.items()}
    strokes = {name: {"topic": st.topic, "rate_hz": st.rate_hz, "n_frames": st.n_frames, "n_modes": st.n_modes,
                      "rms_pm": _pm(st.rms), "rms_with_global_piston_pm": _pm(st.rms_with_global_piston),
                      "peak_pm": _pm(st.peak), "drift_rate_pm_per_s": _pm(st.drift_rate),
                      "mean_first_tenth_pm": _pm(st.mean_first), "mean_last_tenth_pm": _pm(st.mean_last),
                      "limit_pm": _pm(st.limit), "fraction_at_limit": st.at_limit}
               for name, st in result.strokes.items()}
    return {
        "bag": bag_path, "sigma10_pm": _pm(SIGMA_10_M),
        "stroke_definition": "segment-mode command as a position: rms over modes and frames (mean included), global "
                             "piston projected out (kept: *_with_global_piston_pm); drift: rms over modes of the "
                             "per-mode least-squares slope, and of the mean over the first / last tenth of the run",
        "strokes": strokes,
        "wfe_definition": "per-mode rms: sqrt of the band integral of the mode-averaged one-sided Hann PSD, "
                          "f_min..loop Nyquist; *_total_pm: modes' variances summed",
        "global_piston_convention": GLOBAL_PISTON_CONVENTION,
        "loops": loops, "sensors": sensors, "scenario": result.scenario, "notes": result.notes,
        "etf_definition": "measured: closed/open ratio of the mode-averaged PSDs over log-spaced bins, with the "
                          f"{CONFIDENCE:.0%} F-distribution band (conservative: closed and open share the "
                          "disturbance); "
                          "modelled: the loop's rejection |1/(1+L)|^2 for its recorded rate, latency, gain and leak "
                          "(loop_model), dense and per bin as measured (with the sensor noise it feeds back); "
                          "bandwidth: lowest frequency where the ratio rises through 1 (0 dB); peak: largest ratio",
        "architecture": result.architecture, "run": result.run,
        "etf": {key: e.to_json_dict(curves=etf_curves) for key, e in result.etfs.items()},
        **({"psd": psd_summary(result)} if psd else {}),
    }

"""A WaveDriver bag as an Adaptive Optics Telemetry (AOT) FITS file, written with aotpy (the optional extra ``aot``).

AO scientists analyse telemetry in the AOT standard (FITS; the ``aotpy`` package reads, writes and checks it).
:func:`export_aot` reads a bag with :class:`~wavedriver_sim.bag.read.BagReader` (a truncated bag is read as far
as it goes), finds its topics through the graph manifest the recorder kept in it (the analysis roles, the
commands' ``applies``, the loops' telemetry by producer), builds an ``aotpy.AOSystem`` and writes it with
aotpy's own writer, atomically.  No ROS here; aotpy is imported only when an export runs.

What goes where (units as on the wire: m rms of wavefront on rms-normalised modes; time: simulated s):

- loops: ``HBDM segment loop`` (LGS WFS -> HBDM, base rate), ``HBDM tip/tilt/focus loop`` (PL, or the LGS WFS
  when the HBDM takes tip/tilt/focus from it, -> HBDM) and ``M1 metrology loop`` (laser metrology -> M1
  segments), each a ControlLoop with FRAMERATE (the scenario's rates), DELAY = 1 + tau_s x FRAMERATE frames
  (exposure mid-point to held-command mid-point), TIME_FILTER_NUM/DEN from the loop telemetry's gain and leak
  (the integrator c_k = leak c_(k-1) + gain m_k, C(z) = g / (1 - l z^-1): NUM = [g], DEN = [1, -l] per mode),
  MODES (the mode maps) and, for the HBDM's two loops, MODES_TO_COMMANDS (which command columns each drives).
  COMMANDS: ``hbdm/command`` (with the segment loop: the whole HBDM command, both loops' outputs) and
  ``m1/command``; the tip/tilt/focus loop's own output is its MODAL_COEFFICIENTS (the HBDM command's last three
  columns at the frames the loop updates them).
- wavefront sensors: ``lgs_wfs/measurement``, ``pl_wfs/measurement``, ``m1/measurement``: MEASUREMENTS
  (frames x 1 x modes: the reconstructed modal coefficients, one "subaperture" per mode), and each one's
  noiseless reconstruction as a second sensor ``<id> noiseless`` (what sigma_n is measured against);
  ``lgs_wfs/image`` (when recorded) as the LGS WFS detector's PIXEL_INTENSITIES.
- correctors: the HBDM and the M1 segment actuators as deformable mirrors whose actuators are the modes
  (INFLUENCE_FUNCTION = the mode maps, PUPIL_MASK).
- sources: the LGS spacecraft's laser (a Rayleigh LGS at the median range, launched by a laser launch
  telescope, the spacecraft, whose TRANSFORMATION_MATRIX holds the lateral offset x, y of ``lgs/state`` per
  frame), the NGS, the M1 metrology laser.
- the pupil and the modal basis (segment piston/tip/tilt, Zernike tip/tilt/focus) from the installed pupil
  provider (entry-point group ``wavedriver.pupils``, declared by wavedriver_wfs): the main telescope's
  PUPIL_MASK and segments, the loops' MODES.
- time: one AOT_TIME row per stream, TIMESTAMPS = header stamps (simulated s since the run start, end of each
  frame; not Unix time), FRAME_NUMBERS = the messages' frame indices.

What the standard cannot hold (the simulation's truth topics, most of the LGS state, telemetry summaries, ...)
is listed in :attr:`Export.left_out`, in the file's primary header (``WDLOSTnn`` cards) and by the CLI; the
stand-ins chosen where AOT has no matching type (its WFS types are Shack-Hartmann and Pyramid only, its LGS
types sodium and Rayleigh) are in :attr:`Export.conventions` and the ``WDCONVnn`` cards.
"""
from __future__ import annotations

import importlib
import importlib.metadata
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from wavedriver_sim.atomic_file import replace_atomically
from wavedriver_sim.bag.analysis import bag_manifest, topics_of
from wavedriver_sim.bag.read import (
    SCENARIO_KEY,
    SCENARIO_TYPE,
    BagError,
    BagReader,
    first_of_each_frame,
    scenario_of,
)
from wavedriver_sim.errors import InputError
from wavedriver_sim.graph import manifest as graph_manifest
from wavedriver_sim.graph.messages import MSG_PACKAGE, typestore
from wavedriver_sim.graph.scenario import Rates
from wavedriver_sim.physics.conventions import N_TTF

EXTRA = "aot"  # the optional extra (setup.py extras_require) that installs aotpy
PUPIL_GROUP = "wavedriver.pupils"  # entry points: (pupil name, pixels per pupil) -> dict of arrays
DEFAULT_PUPIL_PIXELS = 48
SUFFIX = ".fits"
W = f"{MSG_PACKAGE}/msg/"
LOOP_TELEMETRY, LGS_STATE, WFS_MEASUREMENT = W + "LoopTelemetry", W + "LgsState", W + "WfsMeasurement"
IMAGE = "sensor_msgs/msg/Image"
VECTOR = {W + "WfsMeasurement": "coefficients", W + "ActuatorCommand": "command", W + "LgsState": "tip_tilt_focus"}
TRUTH_ROLES = {"open_loop": "the telescope's open-loop wavefront (the disturbance)",
               "closed_loop": "the science-path residual", "m1_error": "the true M1 segment error",
               "ngs_residual": "the residual the NGS path sees, averaged over each PL frame"}


class MissingExtra(InputError):
    """aotpy (the optional extra ``aot``) is not installed."""


def require_aotpy():
    """The aotpy module; :class:`MissingExtra` naming the extra when it is not installed."""
    try:
        return importlib.import_module("aotpy")
    except ImportError as exc:
        raise MissingExtra(f"the AOT export needs aotpy, the optional extra '{EXTRA}' of wavedriver_sim, which is "
                           f"not installed ({exc}); install it with `make aot` (tools/install_aot.sh), or "
                           f"`pip install 'aotpy==3.2.1'` into the project's venv") from None


@dataclass
class Stream:
    """One topic's messages in frame order: frame (n,) indices, stamp (n,) s, msgs (decoded)."""

    topic: str
    msgtype: str
    frame: np.ndarray
    stamp: np.ndarray
    msgs: list

    @property
    def n(self) -> int:
        return len(self.msgs)

    def vectors(self, name: str) -> np.ndarray:
        """(n, m) float64 of the messages' vector field ``name``."""
        return np.array([np.asarray(getattr(m, name), dtype=np.float64) for m in self.msgs]).reshape(self.n, -1)

    def median(self, name: str) -> float:
        return float(np.median([float(getattr(m, name)) for m in self.msgs]))


@dataclass
class Export:
    """What :func:`export_aot` wrote: see :meth:`summary`."""

    bag: Path
    out: Path
    ao_mode: str
    streams: dict[str, dict[str, Any]]
    loops: list[dict[str, Any]]
    wavefront_sensors: list[dict[str, Any]]
    wavefront_correctors: list[dict[str, Any]]
    sources: list[dict[str, Any]]
    left_out: list[dict[str, str]]
    conventions: list[str]
    notes: list[str]
    bytes: int = 0
    versions: dict[str, str] = field(default_factory=dict)

    def summary(self) -> dict[str, Any]:
        """JSON-ready: what was exported (per topic of the bag: ``in_bag`` messages, ``exported`` frames,
        ``expected`` in a complete run, ``missing`` of those, ``exported_as``: where they went), the loops,
        sensors, correctors and sources written, what was left out and why, the stand-ins, and the reader's notes
        (what a truncated bag lost)."""
        return {"bag": str(self.bag), "aot": str(self.out), "bytes": self.bytes, **self.versions,
                "ao_mode": self.ao_mode, "streams": self.streams, "loops": self.loops,
                "wavefront_sensors": self.wavefront_sensors, "wavefront_correctors": self.wavefront_correctors,
                "sources": self.sources, "left_out": self.left_out, "conventions": self.conventions,
                "notes": self.notes}


# ---------------------------------------------------------------------------------------------- reading
@dataclass
class _Topics:
    """The bag's topics by what they are (full names in the bag; None where the run has none)."""

    scenario: str | None = None
    lgs_wfs: str | None = None
    pl_wfs: str | None = None
    m1_measurement: str | None = None
    hbdm_command: str | None = None
    m1_command: str | None = None
    hbdm_telemetry: str | None = None
    m1_telemetry: str | None = None
    lgs_state: str | None = None
    lgs_image: str | None = None
    truth: dict[str, str] = field(default_factory=dict)  # topic -> what it is
    expected: dict[str, int | None] = field(default_factory=dict)  # topic -> messages in a complete run

    def wanted(self) -> list[str]:
        names = [self.scenario, self.lgs_wfs, self.pl_wfs, self.m1_measurement, self.hbdm_command, self.m1_command,
                 self.hbdm_telemetry, self.m1_telemetry, self.lgs_state, self.lgs_image]
        return [n for n in names if n is not None]


def _find_topics(reader: BagReader) -> tuple[_Topics, graph_manifest.Manifest, str]:
    """Topics by manifest role, the commands by the corrector they drive, the loops' telemetry by the commands'
    producers, the LGS state and image by type and producer (only topics the bag holds); the manifest; the
    graph's namespace."""
    manifest = bag_manifest(reader.custom_data)
    roles = topics_of(reader.custom_data, reader.topics)
    ns = roles.namespace

    def held(entry: graph_manifest.TopicEntry | None) -> str | None:
        if entry is None:
            return None
        name = f"{ns}/{entry.name}"
        return name if name in reader.topics else None

    def first(msgtype: str | None = None, applies: str | None = None,
              producers: tuple[str, ...] | None = None) -> graph_manifest.TopicEntry | None:
        """The manifest's first topic of that type, driving that corrector, published by one of ``producers``."""
        return next((t for t in manifest.topics if (msgtype is None or t.msgtype == msgtype)
                     and (applies is None or t.applies == applies)
                     and (producers is None or bool(set(t.producers) & set(producers)))), None)

    out = _Topics()
    out.scenario = held(manifest.role_topic("scenario"))
    out.lgs_wfs = held(manifest.role_topic("lgs_measurement"))
    out.pl_wfs = held(manifest.role_topic("pl_measurement"))
    out.m1_measurement = held(manifest.role_topic("m1_measurement"))
    hbdm, m1 = first(applies="hbdm"), first(applies="m1")
    out.hbdm_command, out.m1_command = held(hbdm), held(m1)
    if hbdm is not None:
        out.hbdm_telemetry = held(first(LOOP_TELEMETRY, producers=hbdm.producers))
    if m1 is not None:
        out.m1_telemetry = held(first(LOOP_TELEMETRY, producers=m1.producers))
    out.lgs_state = held(first(LGS_STATE))
    lgs = manifest.role_topic("lgs_measurement")
    if lgs is not None:
        out.lgs_image = held(first(IMAGE, producers=lgs.producers))
    for role, what in TRUTH_ROLES.items():
        name = held(manifest.role_topic(role))
        if name is not None:
            out.truth[name] = what
    return out, manifest, ns


def _expected(topics: _Topics, manifest: graph_manifest.Manifest, scenario: dict | None, ns: str) -> None:
    """Fill ``topics.expected``: each topic's message count in a complete run of the scenario (None if unknown)."""
    try:
        sc = scenario or {}
        rates = Rates(float(sc["base_rate_hz"]), int(sc["m1_ratio"]), int(sc.get("pl_ratio") or 0), bool(sc["hbdm"]))
        n_frames = int(sc["n_frames"])
        shared = {"telemetry_rate_hz": float(sc["telemetry_rate_hz"])}
    except (KeyError, TypeError, ValueError):
        return
    for entry in manifest.topics:
        name = f"{ns}/{entry.name}"
        if entry.per == "pl" and not rates.pl_ratio:
            continue
        topics.expected[name] = graph_manifest.expected_count(entry, n_frames, rates, shared)


def _read(reader: BagReader, topics: _Topics, notes: list[str]) -> tuple[dict[str, Stream], str | None]:
    """The wanted topics' messages as frame-ordered streams (duplicates and odd vector lengths dropped, noted),
    and the scenario topic's JSON text (None if not read)."""
    store = typestore()
    rows: dict[str, list] = {}
    bad: Counter = Counter()
    scenario_text = None
    for topic, msgtype, _, data in reader.messages(topics.wanted()):
        try:
            msg = store.deserialize_cdr(data, msgtype)
        except Exception:  # noqa: BLE001 - a damaged message: skip it, count it
            bad[topic] += 1
            continue
        if topic == topics.scenario:
            scenario_text = str(msg.parameters_json) if msgtype == SCENARIO_TYPE else None
            continue
        rows.setdefault(topic, []).append(msg)
    for topic, n in sorted(bad.items()):
        notes.append(f"{topic}: {n} messages could not be deserialised and were skipped")
    streams = {}
    for topic, msgs in rows.items():
        stream = _stream(topic, reader.topics[topic].msgtype, msgs, notes)
        if stream is not None:
            streams[topic] = stream
    return streams, scenario_text


def _stamp(msg) -> float:
    return msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec


def _length(msg, msgtype: str) -> tuple[int, ...]:
    """The shape of a message's array (a vector's length, an image's height and width; () for none)."""
    if msgtype == IMAGE:
        return int(msg.height), int(msg.width)
    name = VECTOR.get(msgtype)
    return (int(np.size(getattr(msg, name))),) if name else ()


def _stream(topic: str, msgtype: str, msgs: list, notes: list[str]) -> Stream | None:
    """Frame-ordered (images: stamp-ordered, numbered 0..), the first of duplicate frames kept, the messages with
    the most common vector length kept (both noted)."""
    lengths = Counter(_length(m, msgtype) for m in msgs)
    common, _ = lengths.most_common(1)[0]
    if len(lengths) > 1:
        notes.append(f"{topic}: {len(msgs) - lengths[common]} messages with another array shape than the "
                     "others dropped")
        msgs = [m for m in msgs if _length(m, msgtype) == common]
    if msgtype == IMAGE:
        msgs.sort(key=_stamp)
        frames = np.arange(len(msgs))
    else:
        msgs.sort(key=lambda m: int(m.frame))
        frames = np.array([int(m.frame) for m in msgs], dtype=np.int64)
    keep = first_of_each_frame(frames, topic, notes)
    msgs = [m for m, k in zip(msgs, keep) if k]
    frames = frames[keep]
    return Stream(topic, msgtype, frames, np.array([_stamp(m) for m in msgs]), msgs) if msgs else None


def _ranges(missing: np.ndarray, limit: int = 4) -> str:
    """'3..9, 15, ...' for sorted frame indices."""
    if missing.size == 0:
        return ""
    breaks = np.flatnonzero(np.diff(missing) != 1) + 1
    parts = [f"{r[0]}..{r[-1]}" if r.size > 1 else f"{r[0]}" for r in np.split(missing, breaks)]
    return ", ".join(parts[:limit]) + (f" and {len(parts) - limit} more runs" if len(parts) > limit else "")


def _losses(streams: dict[str, Stream], topics: _Topics, notes: list[str]) -> dict[str, dict[str, Any]]:
    """Per exported stream: frames exported, expected and missing (noted when any are missing)."""
    out = {}
    for name, s in streams.items():
        expected = topics.expected.get(name)
        telemetry = s.msgtype == LOOP_TELEMETRY
        info: dict[str, Any] = {"msgtype": s.msgtype, "exported": s.n, "expected": expected,
                                "first_frame": int(s.frame[0]), "last_frame": int(s.frame[-1])}
        if expected is not None and not telemetry and s.msgtype != IMAGE:
            missing = np.setdiff1d(np.arange(expected), s.frame)
            info["missing"] = int(missing.size)
            if missing.size:
                notes.append(f"{name}: {s.n} of {expected} frames exported; frames {_ranges(missing)} are not in "
                             "the bag (lost)")
        elif expected is not None and s.n < expected:
            info["missing"] = expected - s.n
            notes.append(f"{name}: {s.n} of {expected} messages exported; the rest are not in the bag (lost)")
        out[name] = info
    return out


# ---------------------------------------------------------------------------------------------- the pupil
def pupil_provider(name: str, pixels_per_pupil: int, notes: list[str]) -> dict[str, Any] | None:
    """The pupil and modal bases of ``name`` from the installed providers (entry-point group PUPIL_GROUP);
    None (noted) when none is installed or none knows the pupil."""
    entries = sorted(importlib.metadata.entry_points(group=PUPIL_GROUP), key=lambda e: e.name)
    for ep in entries:
        try:
            return ep.load()(name, pixels_per_pupil)
        except InputError as exc:
            notes.append(f"pupil provider {ep.value}: {exc}")
    if not entries:
        notes.append(f"no pupil provider installed (entry-point group {PUPIL_GROUP}, declared by wavedriver_wfs)")
    return None


# ---------------------------------------------------------------------------------------------- telemetry
@dataclass
class _Filter:
    """A sub-loop's leaky integrator from the telemetry: gain, leak (n_modes,), the window it is from, changes."""

    gain: np.ndarray
    leak: np.ndarray
    stamp: float
    changed_at: float | None = None  # stamp of the first window whose values differ


def _split_telemetry(msg, n_first: int, sub_loops: int) -> list[tuple[np.ndarray, np.ndarray] | None]:
    """(gain, leak) of each sub-loop's integrator from one LoopTelemetry (None for a sub-loop that is not an
    integrator now).  The vectors are the sub-loops' ``telemetry_gains`` concatenated in command order: an
    integrator gives gain and leak per mode, an LQG its Kalman gains and no leak, an NN nothing
    (wavedriver_control.nodes.loop_common); the first sub-loop has ``n_first`` modes, a second one N_TTF."""
    gain, leak = np.asarray(msg.gain, dtype=float), np.asarray(msg.leak, dtype=float)
    out: list[tuple[np.ndarray, np.ndarray] | None] = []
    if str(msg.controller_type) == "integrator" and gain.size >= n_first and leak.size >= n_first:
        out.append((gain[:n_first], leak[:n_first]))
        gain, leak = gain[n_first:], leak[n_first:]
    else:
        out.append(None)
        gain = gain[n_first:] if str(msg.controller_type) == "lqg" else gain
    if sub_loops > 1:
        out.append((gain, leak) if gain.size == leak.size == N_TTF else None)
    return out


def _filters(stream: Stream | None, n_first: int, sub_loops: int) -> list[_Filter | None]:
    """Each sub-loop's integrator from its first telemetry window that has one, with the first later change."""
    found: list[_Filter | None] = [None] * sub_loops
    if stream is None:
        return found
    for msg, stamp in zip(stream.msgs, stream.stamp):
        for i, part in enumerate(_split_telemetry(msg, n_first, sub_loops)):
            f = found[i]
            if f is None:
                if part is not None:
                    found[i] = _Filter(part[0].copy(), part[1].copy(), float(stamp))
            elif f.changed_at is None and (part is None or not (np.array_equal(part[0], f.gain)
                                                                 and np.array_equal(part[1], f.leak))):
                f.changed_at = float(stamp)
    return found


def _ttf_from_pl(command_ttf: np.ndarray, frames: np.ndarray, pl_ratio: int, have_pl: bool) -> tuple[bool, str]:
    """Whether the HBDM took tip/tilt/focus from the PL (hbdm_loop.ttf_from_pl, not in the bag), inferred from its
    commands: the PL loop changes them only at the base frames that close a PL frame."""
    consecutive = np.diff(frames) == 1
    changed = np.any(np.diff(command_ttf, axis=0) != 0, axis=1) & consecutive
    at = frames[1:][changed]
    if not have_pl:
        return False, "no PL measurements in the bag: the tip/tilt/focus loop's input is taken to be the LGS WFS"
    if pl_ratio <= 1:
        return True, "PL and LGS frames coincide: the tip/tilt/focus loop's input is taken to be the PL (default)"
    off = at[(at + 1) % pl_ratio != 0]
    if off.size:
        return False, (f"the HBDM tip/tilt/focus commands change at {off.size} base frames that close no PL frame: "
                       "the loop took tip/tilt/focus from the LGS WFS (hbdm_loop.ttf_from_pl false)")
    if at.size:
        return True, ("the HBDM tip/tilt/focus commands change only at the frames closing a PL frame: the loop "
                      "took tip/tilt/focus from the PL (hbdm_loop.ttf_from_pl true)")
    return True, ("the HBDM tip/tilt/focus commands never change: the input is taken to be the PL (the default, "
                  "hbdm_loop.ttf_from_pl true)")


# ---------------------------------------------------------------------------------------------- the file
def _ascii(text: str) -> str:
    return str(text).encode("ascii", "replace").decode("ascii")


class _Builder:
    """Builds the aotpy objects; names every image and time uniquely."""

    def __init__(self, aotpy: Any) -> None:
        self.aotpy = aotpy
        self.times: dict[str, Any] = {}

    def time(self, uid: str, stamps: np.ndarray, frames: np.ndarray):
        if uid not in self.times:
            self.times[uid] = self.aotpy.Time(uid, timestamps=[float(t) for t in stamps],
                                              frame_numbers=[float(f) for f in frames])
        return self.times[uid]

    def image(self, name: str, data: np.ndarray, unit: str | None = None, time=None, **meta: Any):
        md = [self.aotpy.Metadatum(k.upper(), _ascii(v) if isinstance(v, str) else v) for k, v in meta.items()
              if v is not None]
        return self.aotpy.Image(name, np.ascontiguousarray(data), unit=unit, time=time, metadata=md)


def _check_out(out: Path, force: bool) -> None:
    if out.suffix.lower() != SUFFIX:
        raise InputError(f"--aot {out}: the AOT file name must end in {SUFFIX}")
    if out.is_dir():
        raise InputError(f"--aot {out} is a directory; give a file name ending in {SUFFIX}")
    if out.exists() and not force:
        raise InputError(f"--aot {out} exists; pass --force to replace it")


def export_aot(bag: str | Path, out: str | Path, *, force: bool = False,
               pupil_pixels: int = DEFAULT_PUPIL_PIXELS) -> Export:
    """Write the AOT file ``out`` (.fits) of ``bag``; see the module docstring.

    InputError (exit code 2 in the CLI) for a missing or unreadable bag, a bag with nothing to export, an
    output that exists (unless ``force``) or a bad name, and aotpy not installed (:class:`MissingExtra`).  A
    truncated bag is exported as far as it goes; the notes say what was lost.  The file is written to a
    temporary beside ``out`` and moved into place: a failed export leaves no half-written file.
    """
    bag, out = Path(bag), Path(out)
    _check_out(out, force)
    if not (isinstance(pupil_pixels, int) and 8 <= pupil_pixels <= 512):
        raise InputError(f"--pupil-pixels must be an integer in [8, 512], got {pupil_pixels}")
    notes: list[str] = []
    reader = BagReader(bag, notes)  # a missing or unreadable bag is reported first
    aotpy = require_aotpy()
    topics, manifest, ns = _find_topics(reader)
    streams, scenario_text = _read(reader, topics, notes)
    scenario = scenario_of(reader.custom_data, scenario_text, notes)
    _expected(topics, manifest, scenario, ns)
    counts = _losses(streams, topics, notes)
    if not any(s in streams for s in (topics.lgs_wfs, topics.pl_wfs, topics.m1_measurement, topics.hbdm_command,
                                      topics.m1_command)):
        raise BagError(f"bag {bag} has nothing to export to AOT: no WFS measurements and no corrector commands "
                       f"(topics: {', '.join(sorted(reader.topics)) or 'none'})"
                       + (f"; {'; '.join(notes)}" if notes else ""))
    config = reader.custom_data.get(SCENARIO_KEY) if scenario is not None else None
    exporter = _Exporter(aotpy, bag, streams, topics, scenario, config or scenario_text, notes, pupil_pixels)
    system = exporter.build()
    if scenario is not None:
        exporter.put(topics.scenario, "CONFIG (primary header): the scenario's JSON")
    unexported = sorted(set(reader.topics) - set(topics.wanted()) - set(topics.truth))
    for name in unexported:
        exporter.lost(name, "not a stream of the AO system (run bookkeeping or a topic of another node)")
    for name in sorted(set(streams) - set(exporter.where)):
        exporter.lost(name, "read, but no part of the AO system written refers to it (see the notes)")
    exporter.header(system)

    def write(tmp: Path) -> None:
        system.write_to_file(tmp, file_type="fits")

    replace_atomically(out, write)
    result = exporter.result(out, system)
    for name, topic in reader.topics.items():  # every topic of the bag, exported or not
        where = result.streams.get(name, {}).get("exported_as", [])
        info = counts.get(name, {"msgtype": topic.msgtype, "exported": int(bool(where)) if topic.count else 0})
        result.streams[name] = {"in_bag": topic.count, **info, "exported_as": where}
    result.notes = notes
    result.bytes = out.stat().st_size
    result.versions = {"aot_version": _aot_version(), "aotpy_version": importlib.metadata.version("aotpy")}
    return result


def _aot_version() -> str:
    try:
        return str(importlib.import_module("aotpy.io.fits.compat").latest_version)
    except (ImportError, AttributeError):
        return "unknown"


class _Exporter:
    """One export: the bag's streams -> aotpy objects, and the record of where each went."""

    def __init__(self, aotpy: Any, bag: Path, streams: dict[str, Stream], topics: _Topics, scenario: dict | None,
                 scenario_text: str | None, notes: list[str], pupil_pixels: int) -> None:
        self.aotpy, self.bag, self.s, self.t = aotpy, bag, streams, topics
        self.sc = scenario or {}
        self.scenario_text = scenario_text
        self.notes = notes
        self.pupil_pixels = pupil_pixels
        self.b = _Builder(aotpy)
        self.where: dict[str, list[str]] = {}
        self.left_out: list[dict[str, str]] = []
        self.conventions: list[str] = []
        self.loops: list[dict[str, Any]] = []
        self.sensors: list[dict[str, Any]] = []
        self.correctors: list[dict[str, Any]] = []
        self.sources: list[dict[str, Any]] = []

    # ---- bookkeeping
    def put(self, topic: str | None, where: str) -> None:
        if topic is not None:
            self.where.setdefault(topic, []).append(where)

    def lost(self, what: str, why: str) -> None:
        self.left_out.append({"what": what, "why": why})

    def rate(self, key: str, stream: Stream | None) -> float | None:
        value = self.sc.get(key)
        if value:
            return float(value)
        if stream is not None and stream.n >= 2:
            dt = np.diff(stream.stamp) / np.maximum(np.diff(stream.frame), 1)
            if np.median(dt) > 0:
                self.notes.append(f"{key} not in the scenario; {1 / np.median(dt):.6g} Hz from the {stream.topic} "
                                  "stamps")
                return float(1 / np.median(dt))
        return None

    def delay(self, rate: float | None) -> float | None:
        tau = self.sc.get("tau_s")
        return None if tau is None or not rate else 1.0 + float(tau) * rate

    # ---- the whole system
    def build(self):
        a, sc = self.aotpy, self.sc
        s, t = self.s, self.t
        hbdm_cmd, m1_cmd = s.get(t.hbdm_command or ""), s.get(t.m1_command or "")
        lgs, pl, m1m = s.get(t.lgs_wfs or ""), s.get(t.pl_wfs or ""), s.get(t.m1_measurement or "")
        n_seg = sc.get("n_segment_modes") or (m1_cmd.vectors("command").shape[1] if m1_cmd else None)
        pupil_name = sc.get("pupil")
        self.pupil = pupil_provider(pupil_name, self.pupil_pixels, self.notes) if pupil_name else None
        if pupil_name is None:
            self.notes.append("the scenario names no pupil: no pupil mask and no mode maps")
        if self.pupil is not None and n_seg is not None and self.pupil["segment_modes"].shape[0] != n_seg:
            self.notes.append(f"the pupil provider's {pupil_name} has {self.pupil['segment_modes'].shape[0]} segment "
                              f"modes, the bag {n_seg}: no mode maps written")
            self.pupil = None
        if self.pupil is None:
            self.lost("mode maps and pupil mask", "no pupil provider for the run's pupil (see notes)")
        self.system = a.AOSystem(ao_mode="SLAO" if (lgs or hbdm_cmd) else "SCAO",
                                 name=_ascii(f"WaveDriver (HWO) simulation, scenario "
                                             f"{sc.get('scenario_name') or '?'}"),
                                 config=_ascii(self.scenario_text) if self.scenario_text else None)
        self.system.main_telescope = self.telescope()
        self.images()
        sensors = {}
        lgs_source = self.lgs_source() if lgs is not None else None
        ngs = a.NaturalGuideStar("NGS") if pl is not None else None
        metrology = a.RayleighLaserGuideStar("M1 metrology laser") if m1m is not None else None
        if metrology is not None:
            self.conventions.append("M1 metrology source: an AOT sensor needs a source; the metrology's internal laser "
                                    "is written as a 'Rayleigh Laser Guide Star' without distance (AOT has no type "
                                    "for it)")
        for source, what in ((lgs_source, "the LGS spacecraft's laser"), (ngs, "the natural guide star (PL WFS)"),
                             (metrology, "the M1 laser metrology's internal laser")):
            if source is not None:
                self.system.sources.append(source)
                self.sources.append({"uid": source.uid, "type": type(source).__name__, "what": what})
        for stream, source, rate_key in ((lgs, lgs_source, "base_rate_hz"), (pl, ngs, "pl_rate_hz"),
                                         (m1m, metrology, "m1_rate_hz")):
            if stream is not None:
                sensors[stream.topic] = self.sensor(stream, source, self.rate(rate_key, stream))
        if t.lgs_state and t.lgs_state not in s:
            self.notes.append(f"{t.lgs_state}: no readable message")
        hbdm = m1 = None
        if hbdm_cmd is not None:
            hbdm = self.corrector("HBDM", hbdm_cmd, "the high-bandwidth DM (WaveDriver)", full=True)
        if m1_cmd is not None:
            m1 = self.corrector("M1 segments", m1_cmd, "the primary mirror's segment actuators (piston/tip/tilt)")
        n_seg = int(n_seg) if n_seg else None
        if hbdm is not None and n_seg:
            self.hbdm_loops(hbdm, hbdm_cmd, n_seg, sensors.get(t.lgs_wfs or ""), sensors.get(t.pl_wfs or ""))
        if m1 is not None and m1m is not None and n_seg:
            self.m1_loop(m1, m1_cmd, sensors[m1m.topic], n_seg)
        elif m1 is not None:
            self.notes.append("M1 commands without M1 metrology measurements (or segment count): no M1 loop written")
        for name, what in self.t.truth.items():
            self.lost(name, f"{what}: the simulation's truth, which AO telemetry has no place for (read it from the "
                      "bag: wavedriver analyze)")
        return self.system

    def telescope(self):
        a, p = self.aotpy, None
        tel = a.MainTelescope(f"HWO ({self.sc.get('pupil', '?')} pupil)", enclosing_diameter=6.0)
        if self.pupil is None:
            return tel
        p = self.pupil
        tel.enclosing_diameter = float(p["diameter_m"])
        if p["obscuration_m"]:
            tel.obstruction_diameter = float(p["obscuration_m"])
        tel.pupil_mask = self.b.image("PUPIL_MASK", p["mask"].astype(np.int16), None, None,
                                      WDPIXEL=p["pixel_m"], WDNOTE=f"{p['pixels_per_pupil']} px across "
                                      f"{p['diameter_m']:g} m; rows y, columns x")
        centres = [a.Coordinates(float(x), float(y)) for x, y in p["segment_centres_m"]]
        if p["segment_shape"] == "hexagon":
            tel.segments = a.HexagonalSegments(size=p["segment_size_m"], coordinates=centres)
        elif centres:
            tel.segments = a.CircularSegments(size=None, coordinates=centres)
            self.conventions.append(f"segments: AOT has hexagonal and circular segments only; the "
                                    f"{p['segment_shape']} segments of {p['name']} are written as SEGMENT_TYPE "
                                    "'Circle' with their centroids and no SEGMENT_SIZE")
        return tel

    def images(self) -> None:
        """The mode maps (dimensionless: a coefficient c in m gives c m rms of wavefront)."""
        self.seg_modes = self.ttf_modes = self.all_modes = None
        if self.pupil is None:
            return
        p = self.pupil
        note = "rms-normalised over the pupil, not orthonormal; rows y, columns x"
        self.seg_modes = self.b.image("SEGMENT_MODES", p["segment_modes"].astype(np.float32), None, None,
                                      WDBASIS=self.sc.get("segment_basis"), WDNOTE=note)
        self.ttf_modes = self.b.image("TTF_MODES", p["ttf_modes"].astype(np.float32), None, None,
                                      WDBASIS="zernike_noll 2-4", WDNOTE=note)
        self.all_modes = self.b.image("HBDM_MODES", np.concatenate((p["segment_modes"], p["ttf_modes"]))
                                      .astype(np.float32), None, None, WDBASIS=self.sc.get("pupil_basis"),
                                      WDNOTE=note)
        self.conventions.append("modes: rms-normalised over the pupil (mean square 1 on the illuminated pixels), "
                                "not orthonormal: the segment piston/tip/tilt modes also span Zernike tip and tilt")

    def lgs_source(self):
        a, st = self.aotpy, self.s.get(self.t.lgs_state or "")
        llt = a.LaserLaunchTelescope("LGS spacecraft")
        lgs = a.RayleighLaserGuideStar("LGS spacecraft laser", laser_launch_telescope=llt)
        self.conventions.append("LGS: AOT has sodium and Rayleigh laser guide stars only; the WaveDriver spacecraft's "
                                "laser is written as a 'Rayleigh Laser Guide Star' (the LGS at a distance) launched "
                                "from a laser launch telescope, the spacecraft")
        if st is None:
            self.lost("LGS spacecraft motion", "no lgs/state messages in the bag")
            return lgs
        pos = np.array([[m.position.x, m.position.y, m.position.z] for m in st.msgs])
        rng = np.array([float(m.range) for m in st.msgs])
        lgs.distance = float(np.median(rng))
        time = self.b.time(f"{st.topic} frames", st.stamp, st.frame)
        matrix = np.zeros((3, 3, st.n))
        matrix[0, 0] = matrix[1, 1] = matrix[2, 2] = 1.0
        matrix[0, 2], matrix[1, 2] = pos[:, 0], pos[:, 1]
        llt.transformation_matrix = self.b.image(
            "LGS_SPACECRAFT_OFFSET", matrix, None, time, WDTOPIC=st.topic,
            WDNOTE="translation (m) = the spacecraft's lateral offset x, y from the nominal line of sight")
        self.put(st.topic, "LGS spacecraft (laser launch telescope) TRANSFORMATION_MATRIX: lateral x, y; "
                           "LGS DISTANCE: median range")
        self.conventions.append("LGS spacecraft motion: the laser launch telescope's TRANSFORMATION_MATRIX (3 x 3 x "
                                "frames, homogeneous coordinates) translates by the spacecraft's lateral offset x, y "
                                "(m) of each lgs/state frame; the LGS DISTANCE is the median range "
                                f"({lgs.distance:.6g} m, span {np.ptp(rng):.3g} m)")
        self.lost(f"{st.topic}: position z, velocity, range, photon_flux, apparent_magnitude, tip_tilt_focus per "
                  "frame", "AOT sources have no time series; kept: x, y (transformation matrix) and the median "
                  "range")
        return lgs

    def sensor(self, st: Stream, source, rate: float | None):
        """A modal WFS (type Pyramid, DIMENSIONS 1, one 'subaperture' per mode) and its noiseless twin."""
        a, b = self.aotpy, self.b
        first = st.msgs[0]
        sid, wfs_type = str(first.sensor_id) or st.topic.strip("/"), str(first.wfs_type)
        values = st.vectors("coefficients")
        n_modes = values.shape[1]
        time = b.time(f"{st.topic} frames", st.stamp, st.frame)
        exposure, photons = st.median("exposure_time"), st.median("photons_per_frame")
        meta = dict(WDTOPIC=st.topic, WDWFS=wfs_type, WDBASIS=str(first.basis), WDFIRSTM=int(first.first_mode),
                    EXPTIME=exposure, PHOTONS=photons if photons else None)
        detector = None
        if wfs_type != "laser_metrology":
            detector = a.Detector(f"{sid} detector", integration_time=exposure, frame_rate=rate)
        wfs = a.Pyramid(sid, source=source, dimensions=1, n_sides=1, n_valid_subapertures=n_modes,
                        detector=detector, measurements=b.image(
                            f"{sid.upper()}_MEASUREMENTS", values[:, None, :], "m", time, **meta,
                            PHNOISE=bool(first.photon_noise),
                            WDNOTE="reconstructed modal coefficients, m rms of wavefront per mode"))
        self.system.wavefront_sensors.append(wfs)
        self.put(st.topic, f"WFS {sid} MEASUREMENTS ({st.n} x 1 x {n_modes})")
        self.sensors.append({"uid": sid, "wfs_type": wfs_type, "topic": st.topic, "frames": st.n, "modes": n_modes,
                             "rate_hz": rate})
        if not any("WFS TYPE" in c for c in self.conventions):
            self.conventions.append("WFS TYPE: AOT knows 'Shack-Hartmann' and 'Pyramid' only; the ZWFS, the photonic "
                                    "lantern and the M1 laser metrology are written as 'Pyramid' with DIMENSIONS 1, "
                                    "N_SIDES 1 and one 'subaperture' per mode (their MEASUREMENTS are the "
                                    "reconstructed modal coefficients); the real type is the measurements' WDWFS card")
        clean = [np.asarray(m.noiseless_coefficients, dtype=float) for m in st.msgs]
        if all(c.size == n_modes for c in clean):
            twin = a.Pyramid(f"{sid} noiseless", source=source, dimensions=1, n_sides=1, n_valid_subapertures=n_modes,
                             measurements=b.image(f"{sid.upper()}_NOISELESS", np.array(clean)[:, None, :], "m", time,
                                                  **meta, PHNOISE=False,
                                                  WDNOTE=f"the frames of {sid} reconstructed without sensing noise"))
            self.system.wavefront_sensors.append(twin)
            self.put(st.topic, f"WFS '{sid} noiseless' MEASUREMENTS (noiseless_coefficients)")
        elif any(c.size for c in clean):
            self.lost(f"{st.topic}: noiseless_coefficients", "present on only some frames")
        if st.topic == self.t.lgs_wfs and self.t.lgs_image in self.s and detector is not None:
            img = self.s[self.t.lgs_image]
            h, w = int(img.msgs[0].height), int(img.msgs[0].width)
            pix = np.array([np.frombuffer(np.asarray(m.data, dtype=np.uint8).tobytes(), dtype="<f4").reshape(h, w)
                            for m in img.msgs])
            frames = np.rint(img.stamp * rate).astype(np.int64) - 1 if rate else img.frame  # ends of the frames
            detector.pixel_intensities = b.image(f"{sid.upper()}_PIXELS", pix, "count",
                                                 b.time(f"{img.topic} frames", img.stamp, frames),
                                                 WDTOPIC=img.topic, WDNOTE="detector counts (photo-electrons)")
            self.put(img.topic, f"WFS {sid} detector PIXEL_INTENSITIES ({img.n} x {h} x {w})")
        flux = np.array([float(m.photons_per_frame) for m in st.msgs])
        if np.ptp(flux) > 0:
            self.lost(f"{st.topic}: photons_per_frame per frame", "no per-frame flux field for modal sensors; the "
                      "median is the measurements' PHOTONS card")
        return wfs

    def corrector(self, uid: str, st: Stream, what: str, full: bool = False):
        a = self.aotpy
        n = st.vectors("command").shape[1]
        influence = self.all_modes if full else self.seg_modes
        if influence is not None and influence.data.shape[0] != n:
            influence = None
        dm = a.DeformableMirror(uid, telescope=self.system.main_telescope, n_valid_actuators=n,
                                pupil_mask=self.system.main_telescope.pupil_mask, influence_function=influence)
        self.system.wavefront_correctors.append(dm)
        self.correctors.append({"uid": uid, "what": what, "topic": st.topic, "actuators": n,
                                "actuators_are": "modes (m rms of wavefront per unit command)"})
        self.conventions.append(f"corrector {uid}: simulated modally: its {n} actuators are the modes, COMMANDS in m "
                                "rms of wavefront per mode (the corrector subtracts them), INFLUENCE_FUNCTION = the "
                                "mode maps (wavefront per unit command)")
        return dm

    def time_filter(self, prefix: str, f: _Filter | None, loop: str, topic: str | None, kind: str) -> dict:
        """TIME_FILTER_NUM/DEN images of a leaky integrator (and the summary's gain/leak)."""
        if f is None:
            why = "no telemetry in the bag" if topic is None or topic not in self.s else (
                f"the {kind} is not an integrator (its filter is not a gain and a leak)")
            self.lost(f"{loop}: TIME_FILTER_NUM/DEN", why)
            return {}
        num = f.gain[:, None]
        den = np.stack((np.ones_like(f.leak), -f.leak), axis=1)
        out = {"time_filter_num": self.b.image(f"{prefix}_FILTER_NUM", num, None, None, WDTOPIC=topic,
                                               WDFROM=f.stamp),
               "time_filter_den": self.b.image(f"{prefix}_FILTER_DEN", den, None, None, WDTOPIC=topic,
                                               WDFROM=f.stamp)}
        if not any("TIME_FILTER" in c for c in self.conventions):
            self.conventions.append("TIME_FILTER_NUM/DEN: the leaky integrator c_k = l c_(k-1) + g m_k of each mode, "
                                    "C(z) = g / (1 - l z^-1): NUM = [g], DEN = [1, -l] (coefficients of z^0, z^-1), "
                                    "one row per mode, from the loop telemetry's first window")
        self.put(topic, f"{loop} TIME_FILTER_NUM/DEN (gain, leak of the window at {f.stamp:g} s)")
        if f.changed_at is not None:
            self.lost(f"{topic}: the {kind}'s gain/leak from {f.changed_at:g} s on",
                      f"they changed during the run; AOT holds one time filter per loop: the file has the values "
                      f"in force at {f.stamp:g} s")
        return out

    def loop_entry(self, loop, corrector, sensor, rate, f: _Filter | None, extra: dict) -> None:
        self.loops.append({"uid": loop.uid, "input_sensor": sensor.uid, "commanded_corrector": corrector.uid,
                           "framerate_hz": rate, "delay_frames": loop.delay, "latency_s": self.sc.get("tau_s"),
                           "gain": None if f is None else float(np.median(f.gain)),
                           "leak": None if f is None else float(np.median(f.leak)), **extra})

    def hbdm_loops(self, hbdm, cmd: Stream, n_seg: int, lgs_wfs, pl_wfs) -> None:
        a, b, t = self.aotpy, self.b, self.t
        commands = cmd.vectors("command")
        n = commands.shape[1]
        rate = self.rate("base_rate_hz", cmd)
        time = b.time(f"{cmd.topic} frames", cmd.stamp, cmd.frame)
        tel = self.s.get(t.hbdm_telemetry or "")
        seg_f, ttf_f = _filters(tel, n_seg, 2)
        if tel is not None:
            self.lost(f"{tel.topic}: measured_rms, command_rms per window",
                      "summaries of the measurements and commands the file holds")
        if lgs_wfs is None:
            self.notes.append("no LGS WFS measurements: the HBDM segment loop is not written (its commands are lost)")
            self.lost(f"{cmd.topic}", "no LGS WFS measurements in the bag to be the HBDM loop's input sensor")
            return
        seg_select = np.zeros((n, n_seg))
        seg_select[np.arange(n_seg), np.arange(n_seg)] = 1.0
        seg = a.ControlLoop("HBDM segment loop", input_sensor=lgs_wfs, commanded_corrector=hbdm, time=time,
                            commands=b.image("HBDM_COMMANDS", commands, "m", time, WDTOPIC=cmd.topic,
                                             WDNOTE="the whole HBDM command: segment modes from this loop, "
                                                    "tip/tilt/focus from 'HBDM tip/tilt/focus loop' (held)"),
                            framerate=rate, delay=self.delay(rate), modes=self.seg_modes,
                            modes_to_commands=b.image("HBDM_SEGMENTS_TO_COMMANDS", seg_select),
                            **self.time_filter("HBDM_SEGMENTS", seg_f, "HBDM segment loop", t.hbdm_telemetry,
                                               "segment controller"))
        self.system.loops.append(seg)
        self.put(cmd.topic, f"loop 'HBDM segment loop' COMMANDS ({cmd.n} x {n})")
        self.loop_entry(seg, hbdm, lgs_wfs, rate, seg_f, {"modes": n_seg})
        if n != n_seg + N_TTF:
            self.notes.append(f"{cmd.topic}: {n} modes, not {n_seg} segment modes + {N_TTF}: no tip/tilt/focus loop")
            return
        pl_ratio = int(self.sc.get("pl_ratio") or 0)
        from_pl, why = _ttf_from_pl(commands[:, n_seg:], cmd.frame, pl_ratio, pl_wfs is not None)
        self.notes.append(why)
        if from_pl:
            rows = (cmd.frame + 1) % max(pl_ratio, 1) == 0
            sensor, rate_key, frames = pl_wfs, "pl_rate_hz", (cmd.frame[rows] + 1) // max(pl_ratio, 1) - 1
        else:
            rows = np.ones(cmd.n, dtype=bool)
            sensor, rate_key, frames = lgs_wfs, "base_rate_hz", cmd.frame
        ttf_rate = self.rate(rate_key, None) or rate
        ttf_time = b.time("HBDM tip/tilt/focus loop frames", cmd.stamp[rows], frames)
        ttf_select = np.zeros((n, N_TTF))
        ttf_select[n_seg + np.arange(N_TTF), np.arange(N_TTF)] = 1.0
        ttf = a.ControlLoop("HBDM tip/tilt/focus loop", input_sensor=sensor, commanded_corrector=hbdm, time=ttf_time,
                            modal_coefficients=b.image("HBDM_TTF_COEFFICIENTS", commands[rows, n_seg:], "m", ttf_time,
                                                       WDTOPIC=cmd.topic, WDNOTE="the HBDM command's tip/tilt/focus "
                                                       "at the frames this loop updates it"),
                            framerate=ttf_rate, delay=self.delay(ttf_rate), modes=self.ttf_modes,
                            modes_to_commands=b.image("HBDM_TTF_TO_COMMANDS", ttf_select),
                            **self.time_filter("HBDM_TTF", ttf_f, "HBDM tip/tilt/focus loop", t.hbdm_telemetry,
                                               "tip/tilt/focus controller"))
        self.system.loops.append(ttf)
        self.put(cmd.topic, f"loop 'HBDM tip/tilt/focus loop' MODAL_COEFFICIENTS ({int(rows.sum())} x {N_TTF})")
        self.loop_entry(ttf, hbdm, sensor, ttf_rate, ttf_f, {"modes": N_TTF, "input_inferred": why})

    def m1_loop(self, m1, cmd: Stream, sensor, n_seg: int) -> None:
        b, t = self.b, self.t
        commands = cmd.vectors("command")
        rate = self.rate("m1_rate_hz", cmd)
        time = b.time(f"{cmd.topic} frames", cmd.stamp, cmd.frame)
        tel = self.s.get(t.m1_telemetry or "")
        (f,) = _filters(tel, commands.shape[1], 1)
        if tel is not None:
            self.lost(f"{tel.topic}: measured_rms, command_rms per window",
                      "summaries of the measurements and commands the file holds")
        loop = self.aotpy.ControlLoop("M1 metrology loop", input_sensor=sensor, commanded_corrector=m1, time=time,
                                      commands=b.image("M1_COMMANDS", commands, "m", time, WDTOPIC=cmd.topic),
                                      framerate=rate, delay=self.delay(rate), modes=self.seg_modes,
                                      **self.time_filter("M1", f, "M1 metrology loop", t.m1_telemetry, "controller"))
        self.system.loops.append(loop)
        self.put(cmd.topic, f"loop 'M1 metrology loop' COMMANDS ({cmd.n} x {commands.shape[1]})")
        self.loop_entry(loop, m1, sensor, rate, f, {"modes": commands.shape[1]})

    # ---- the header and the record
    def header(self, system) -> None:
        """The export's own cards in the primary header: what is where, the stand-ins, what was left out."""
        md = self.aotpy.Metadatum
        cards = [md("WDBAG", _ascii(f"exported from the WaveDriver bag {self.bag.resolve()}")),
                 md("WDSCEN", _ascii(str(self.sc.get("scenario_name", "")))),
                 md("WDSEED", self.sc.get("seed")),
                 md("WDTIME", "TIMESTAMPS: simulated s since the run start (end of each frame), not Unix time; the "
                    "bag holds no wall-clock time, so no DATE-BEG/DATE-END"),
                 md("WDUNITS", "measurements, commands, modal coefficients: m rms of wavefront per mode"),
                 md("WDDELAY", "DELAY = 1 + tau_s x FRAMERATE frames (exposure mid-point to held-command mid-point), "
                    f"tau_s = {self.sc.get('tau_s')} s")]
        cards += [md(f"WDCONV{i:02d}", _ascii(text)) for i, text in enumerate(self.conventions, 1)]
        cards += [md(f"WDLOST{i:02d}", _ascii(f"{item['what']}: {item['why']}"))
                  for i, item in enumerate(self.left_out, 1)]
        cards += [md(f"WDNOTE{i:02d}", _ascii(text)) for i, text in enumerate(self.notes, 1)]
        system.metadata = [c for c in cards if c.value is not None]

    def result(self, out: Path, system) -> Export:
        streams = {name: {"exported_as": where} for name, where in self.where.items()}
        return Export(bag=self.bag, out=out, ao_mode=system.ao_mode, streams=streams, loops=self.loops,
                      wavefront_sensors=self.sensors, wavefront_correctors=self.correctors, sources=self.sources,
                      left_out=self.left_out, conventions=self.conventions, notes=self.notes)


def summary_text(result: Export) -> str:
    """The CLI's report of an export."""
    doc = result.summary()
    lines = [f"wrote {doc['aot']} ({doc['bytes'] / 1e6:.2f} MB): AOT {doc.get('aot_version')} by aotpy "
             f"{doc.get('aotpy_version')}, {doc['ao_mode']}, from {doc['bag']}"]
    for lp in doc["loops"]:
        gain = "" if lp["gain"] is None else f", gain {lp['gain']:.4g}, leak {lp['leak']:.4g} (median over modes)"
        delay = "" if lp["delay_frames"] is None else f", delay {lp['delay_frames']:.4g} frames"
        lines.append(f"  loop {lp['uid']}: {lp['input_sensor']} -> {lp['commanded_corrector']}, "
                     f"{lp['framerate_hz']:g} Hz{delay}{gain}")
    lines.append("streams (messages in the bag -> exported as):")
    for name, info in sorted(doc["streams"].items()):
        where = "; ".join(info["exported_as"]) or "not exported"
        expected = info.get("expected")
        count = f"{info['in_bag']}" + (f" of {expected}" if expected is not None and info.get("missing") else "")
        lines.append(f"  {name}: {count} -> {where}")
    if doc["left_out"]:
        lines.append("left out (no place for them in the AOT standard, or not in the bag):")
        lines += [f"  - {item['what']}: {item['why']}" for item in doc["left_out"]]
    if doc["conventions"]:
        lines.append("stand-ins and conventions (also in the file's WDCONVnn cards):")
        lines += [f"  - {c}" for c in doc["conventions"]]
    if doc["notes"]:
        lines.append("notes:")
        lines += [f"  - {n}" for n in doc["notes"]]
    return "\n".join(lines)


__all__ = ["DEFAULT_PUPIL_PIXELS", "EXTRA", "Export", "MissingExtra", "export_aot", "pupil_provider", "require_aotpy",
           "summary_text"]

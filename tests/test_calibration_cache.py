"""The frame-sensor calibration cache: a stored sensor measures bitwise as a calibrated one, and loads without hcipy."""
from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

from wavedriver_sim.atomic_file import temporary_path
from wavedriver_wfs.calibration import cache as calibration_cache
from wavedriver_wfs.calibration.cache import entry_path, frame_sensor

pytestmark = pytest.mark.unit

SENSOR = ("zwfs", "circular", "ttf", 12)


def _frames(sensor, n: int = 50) -> np.ndarray:
    rng, draw = np.random.default_rng(1), np.random.default_rng(2)
    out = []
    for _ in range(n):
        a = 30e-12 * draw.standard_normal(sensor.n_modes)
        out += [*sensor.measure(a, 10 ** draw.uniform(3, 9), rng), *sensor.measure(a, 1e6, None)]
    return np.array(out)


def test_a_cached_sensor_measures_bitwise_as_the_calibrated_one(tmp_path):
    calibrated, cached = frame_sensor(*SENSOR, cache_dir=tmp_path)
    assert not cached and calibrated.sensor is not None
    loaded, cached = frame_sensor(*SENSOR, cache_dir=tmp_path)
    assert cached and loaded.sensor is None
    assert loaded.normalisation == calibrated.normalisation == "photons"
    for name, array in calibrated.arrays().items():
        np.testing.assert_array_equal(getattr(loaded, name), array, err_msg=name)
    np.testing.assert_array_equal(_frames(loaded), _frames(calibrated))


def test_loading_needs_no_optics(tmp_path):
    frame_sensor(*SENSOR, cache_dir=tmp_path)
    code = ("import sys; from wavedriver_wfs.calibration.cache import frame_sensor; "
            f"s, cached = frame_sensor(*{SENSOR!r}, cache_dir={str(tmp_path)!r}); "
            "print(cached, 'hcipy' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.split() == ["True", "False"]


def test_each_calibration_has_its_own_entry(tmp_path, monkeypatch):
    base = entry_path(tmp_path, *SENSOR)
    assert entry_path(tmp_path, *SENSOR, progress=True) == base  # progress output changes no calibration
    others = {entry_path(tmp_path, "zwfs", "circular", "ttf", 16), entry_path(tmp_path, "pcwfs", "circular", "ttf", 12),
              entry_path(tmp_path, *SENSOR, svd_cutoff=1e-2)}
    assert len(others) == 3 and base not in others
    monkeypatch.setattr(calibration_cache, "code_version", lambda: "an edited sensor model")
    assert entry_path(tmp_path, *SENSOR) != base


def test_the_least_recently_used_entries_go_when_the_cache_is_full(tmp_path, monkeypatch):
    """A load marks its entry used; a store removes the least recently used entries beyond MAX_BYTES."""
    versions = iter(f"code version {i}" for i in range(100))
    monkeypatch.setattr(calibration_cache, "code_version", lambda: next(versions))
    paths = []
    for i in range(3):  # three code versions' entries, used at t = 1000, 2000, 3000 s
        frame_sensor(*SENSOR, cache_dir=tmp_path)
        paths.append(max((tmp_path / calibration_cache.SUBDIR).glob("*.npz"), key=lambda p: p.stat().st_mtime_ns))
        os.utime(paths[-1], (1000.0 * (i + 1),) * 2)
    size = paths[0].stat().st_size
    unfinished = temporary_path(tmp_path / calibration_cache.SUBDIR / "x.npz")
    unfinished.write_bytes(b"a writer's unfinished entry")
    monkeypatch.setattr(calibration_cache, "code_version", lambda: "code version 0")  # the oldest: a hit
    assert frame_sensor(*SENSOR, cache_dir=tmp_path)[1]
    assert paths[0].stat().st_mtime > 3000.0
    assert calibration_cache.prune(tmp_path / calibration_cache.SUBDIR, 3 * size) == []
    assert calibration_cache.prune(tmp_path / calibration_cache.SUBDIR, 2 * size, keep=paths[1]) == [paths[2]]
    assert [p.exists() for p in paths] == [True, True, False]
    assert unfinished.exists()
    monkeypatch.setattr(calibration_cache, "MAX_BYTES", size)  # a store keeps its own entry whatever the cap
    monkeypatch.setattr(calibration_cache, "code_version", lambda: "a new code version")
    frame_sensor(*SENSOR, cache_dir=tmp_path)
    assert not any(p.exists() for p in paths)
    assert len(list((tmp_path / calibration_cache.SUBDIR).glob("*-*-*-*.npz"))) == 1


def test_a_damaged_entry_is_calibrated_again(tmp_path, capsys):
    path = entry_path(tmp_path, *SENSOR)
    path.parent.mkdir(parents=True)
    path.write_bytes(b"not an npz")
    sensor, cached = frame_sensor(*SENSOR, cache_dir=tmp_path)
    assert not cached and "unreadable" in capsys.readouterr().err
    assert frame_sensor(*SENSOR, cache_dir=tmp_path)[1]
    np.testing.assert_array_equal(_frames(frame_sensor(*SENSOR, cache_dir=tmp_path)[0]), _frames(sensor))


def test_inconsistent_arrays_are_refused():
    from wavedriver_sim.errors import InputError
    from wavedriver_wfs.sensors.frame import FrameSensor

    with pytest.raises(InputError, match="inconsistent frame-sensor arrays"):
        FrameSensor(np.ones(4), np.ones((5, 3)), np.ones((4, 3)), np.ones(4), "photons")
    with pytest.raises(InputError, match="normalisation must be one of"):
        FrameSensor(np.ones(4), np.ones((4, 3)), np.ones((4, 3)), np.ones(4), "bogus")

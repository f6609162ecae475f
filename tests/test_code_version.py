"""The code version the sweep and calibration caches key on."""
from __future__ import annotations

import hashlib
from pathlib import Path

import pytest

from wavedriver_sim import code_version as cv

pytestmark = pytest.mark.unit


def test_the_version_hashes_every_source_once_per_process(monkeypatch):
    first = cv.code_version()
    assert len(first) == 16 and int(first, 16) >= 0
    digest, hashed = hashlib.sha256(), set()
    for package in cv.CODE_PACKAGES:
        folder, files = cv._source_files(package)
        for path in files:
            digest.update(f"{package}/{path.relative_to(folder)}\0".encode() + path.read_bytes() + b"\0")
            hashed.add(path.resolve())
    assert Path(cv.__file__).resolve() in hashed
    assert digest.hexdigest()[:16] == first  # the sources as they are now, unless edited during this test

    def no_reading(package):
        raise AssertionError("sources read again")

    monkeypatch.setattr(cv, "_source_files", no_reading)
    assert cv.code_version() == first  # the modules that run were imported once: no second hash
    with pytest.raises(AssertionError, match="read again"):
        cv.code_version.__wrapped__()

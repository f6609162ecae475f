"""wavedriver_sim.atomic_file: a file is replaced whole or left as it was."""
import os

import numpy as np
import pytest

from wavedriver_sim.atomic_file import replace_atomically, save_figure_atomic, write_text_atomic
from wavedriver_wfs.cache_dir import save_npz_atomic

pytestmark = pytest.mark.unit


def test_text_is_written_and_replaced_leaving_no_temporary(tmp_path):
    path = tmp_path / "sub" / "result.json"
    write_text_atomic(path, "first\n")
    write_text_atomic(path, "second\n")
    assert path.read_text() == "second\n"
    assert os.listdir(path.parent) == ["result.json"]


def test_a_write_that_fails_leaves_the_old_file_and_no_temporary(tmp_path):
    path = tmp_path / "result.json"
    path.write_text("old")

    def half_then_fail(tmp):
        tmp.write_text("ne")
        raise OSError("disk full")

    with pytest.raises(OSError, match="disk full"):
        replace_atomically(path, half_then_fail)
    assert path.read_text() == "old"
    assert os.listdir(tmp_path) == ["result.json"]


def test_npz_entries_go_through_a_named_temporary(tmp_path, monkeypatch):
    seen = []
    real_replace = os.replace
    monkeypatch.setattr(os, "replace", lambda src, dst: (seen.append(src), real_replace(src, dst)))
    path = tmp_path / "entry.npz"
    save_npz_atomic(path, a=np.arange(3.0))
    assert [os.path.basename(s) for s in seen] == [f".entry.npz.tmp{os.getpid()}"]
    with np.load(path) as f:
        np.testing.assert_array_equal(f["a"], [0.0, 1.0, 2.0])
    assert os.listdir(tmp_path) == ["entry.npz"]


def test_a_figure_is_saved_in_its_suffix_format_and_a_failed_save_keeps_the_old_one(tmp_path):
    from matplotlib.figure import Figure  # no pyplot: no backend or figure state shared with other tests

    fig = Figure()
    fig.add_subplot().plot([0, 1], [1, 0])
    png, pdf = tmp_path / "plot.png", tmp_path / "plot.pdf"
    save_figure_atomic(fig, png, dpi=50)
    save_figure_atomic(fig, pdf)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert pdf.read_bytes()[:5] == b"%PDF-"
    old = png.read_bytes()
    with pytest.raises(TypeError):  # the PNG writer fails after its first bytes (in place: a 124-byte PNG stub)
        save_figure_atomic(fig, png, dpi=50, pil_kwargs={"compress_level": "not a level"})
    assert png.read_bytes() == old
    assert sorted(os.listdir(tmp_path)) == ["plot.pdf", "plot.png"]

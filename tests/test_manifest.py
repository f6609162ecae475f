"""The graph manifest (config/graph.yaml): loading, what a run has, expected counts, the README's sketch."""
from __future__ import annotations

import re
import subprocess
import sys

import pytest
import yaml

from conftest import REPO
from wavedriver_sim.errors import InputError
from wavedriver_sim.graph import manifest
from wavedriver_sim.graph.scenario import SHARED, rates

pytestmark = pytest.mark.unit



def _shared(**values):
    return {**{p.name: p.default for p in SHARED}, **values}


def test_readme_graph_sketch_names_every_manifest_topic():
    text = (REPO / "README.md").read_text()
    sketch = text.split("## The node graph", 1)[1].split("```", 2)[1]
    words = set(re.findall(r"[a-z0-9_]+(?:/[a-z0-9_]+)*", sketch))
    missing = [t.name for t in manifest.load().topics if t.name not in words]
    assert not missing, f"README graph sketch does not name {missing}"
    nodes = [n.name for n in manifest.load().nodes if n.name not in words]
    assert not nodes, nodes


def test_every_name_is_relative_and_every_consumer_runs_with_its_producer():
    graph = manifest.load()
    for wavedriver in (True, False):
        r = rates(_shared(hbdm_rate_hz=100.0 if wavedriver else 0.0))
        running = {n.name for n in graph.active_nodes(r)}
        for topic in graph.active_topics(r, {}):
            assert not topic.name.startswith("/")
            assert set(graph.consumers_running(topic, r)) <= running


def test_m1_only_runs_three_nodes_and_records_the_m1_topics():
    graph = manifest.load()
    r = rates(_shared(hbdm_rate_hz=0.0))
    assert [n.name for n in graph.active_nodes(r)] == ["recorder", "m1_metrology_loop", "telescope"]
    assert [n.name for n in graph.active_nodes(r, record=False)] == ["m1_metrology_loop", "telescope"]
    recorded = {t.name for t in graph.recorded(r, {})}
    assert "telescope/m1_error" in recorded and "lgs_wfs/measurement" not in recorded and "clock" not in recorded


def test_expected_counts_per_loop_frame_and_telemetry_window():
    graph = manifest.load()
    shared = _shared(hbdm_rate_hz=100.0, m1_rate_hz=10.0, pl_rate_hz=1.0, telemetry_rate_hz=10.0)
    r = rates(shared)
    count = {t.name: manifest.expected_count(t, 3000, r, shared) for t in graph.active_topics(r, {})}
    assert count["telescope/residual"] == count["hbdm/command"] == 3000
    assert count["telescope/m1_error"] == count["m1/command"] == 300
    assert count["telescope/ngs_residual"] == count["pl_wfs/measurement"] == 30
    assert count["hbdm/telemetry"] == 300 and count["m1/telemetry"] == 300  # 10 Hz windows
    assert count["scenario"] == 1 and count["run_status"] is None
    assert count["diagnostics"] is None  # per: none, several producers, wall-time paced


def test_the_telescope_waits_for_the_commands_of_both_loops():
    graph = manifest.load()
    r = rates(_shared())
    assert {(t.name, t.per) for t in graph.consumed_by("telescope", r, {})} == {("hbdm/command", "base"),
                                                                                   ("m1/command", "m1")}


def test_a_topic_condition_on_the_producers_parameter():
    graph = manifest.load()
    r = rates(_shared())
    image = graph.topic("lgs_wfs/image")
    assert not image.when.holds(r, {}) and image.when.holds(r, {"lgs_wfs": {"publish_image": True}})


@pytest.mark.parametrize("edit, message", [
    (lambda g: g["topics"]["telescope/residual"].update(producer="nobody"), "unknown node(s) nobody"),
    (lambda g: g["topics"].update({"/abs": {"type": "std_msgs/msg/Header", "producer": "telescope"}}), "relative"),
    (lambda g: g["topics"]["m1/command"].update(qos="fast"), "qos must be one of"),
    (lambda g: g["topics"]["m1/command"].update(per="hourly"), "per must be one of"),
    (lambda g: g["nodes"]["telescope"].pop("module"), "missing module"),
    (lambda g: g["nodes"]["recorder"].update(scheduling="fifo"), "node recorder: scheduling 'fifo' is not one of"),
    (lambda g: g["nodes"]["telescope"].pop("role"), "no node has role clock"),
    (lambda g: g["nodes"]["hbdm_loop"].update(role="recorder"), "role recorder is held by hbdm_loop, recorder"),
    (lambda g: g["topics"]["run_status"].update(role="progress"), "role 'progress' is not one of"),
    (lambda g: g["topics"]["m1/command"].update(applies="tertiary"), "applies must be one of the telescope's"),
    (lambda g: g["topics"]["m1/command"].pop("applies"), "m1/command feeds the clock node telescope"),
    (lambda g: g["topics"]["m1/telemetry"].update(applies="m1"), "has 'applies' but does not feed the clock node"),
    (lambda g: g["qos"]["latched"].update(durability="forever"), "qos.latched: durability must be one of"),
])
def test_a_broken_manifest_is_refused_naming_the_entry(tmp_path, edit, message):
    graph = yaml.safe_load(manifest.default_path().read_text())
    edit(graph)
    path = tmp_path / "graph.yaml"
    path.write_text(yaml.safe_dump(graph))
    with pytest.raises(InputError, match=re.escape(message)):
        manifest.load(path)


def test_reading_every_node_table_imports_no_hcipy():
    """The launcher checks a scenario against every node's TABLE before any node starts; hcipy
    (about 2 s to import) belongs to the sensors' configure, not to that check."""
    code = ("import sys; from wavedriver_sim.graph import manifest; tables = manifest.load().tables(); "
            "print(len(tables), 'hcipy' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert out == [str(len(manifest.load().nodes)), "False"]


def _copy_with(tmp_path, **topics) -> manifest.Manifest:
    graph = yaml.safe_load(manifest.default_path().read_text())
    graph["topics"].update(topics)
    path = tmp_path / "graph.yaml"
    path.write_text(yaml.safe_dump(graph))
    return manifest.load(path)


def test_a_new_command_topic_reaches_the_telescopes_handler_registry(tmp_path):
    """A third loop's command in a copied manifest: the telescope waits for it and applies it with the
    corrector the manifest names, as it does the loops' own (TelescopeModel.corrector)."""
    from wavedriver_sim.physics.telescope_model import TelescopeConfig, TelescopeModel

    graph = _copy_with(tmp_path, **{"tweeter/command": {
        "type": "wavedriver_msgs/msg/ActuatorCommand", "producer": "external", "consumers": ["telescope"],
        "per": "base", "applies": "hbdm"}})
    r = rates(_shared())
    commands = {t.name: t for t in graph.consumed_by("telescope", r, {})}
    assert set(commands) == {"hbdm/command", "m1/command", "tweeter/command"}
    model = TelescopeModel(TelescopeConfig(n_segment_modes=6, base_rate_hz=100.0, subframes=2, m1_ratio=10,
                                           hbdm=True, tau_s=0.0, duration_s=0.2, seed=1, segment_wfe_m=1e-10,
                                           ttf_wfe_m=1e-10, f0_hz=2.0, alpha=-2.0, psd_form="gui", band_max_hz=5.0,
                                           ngs_ratio=10))
    handlers = {name: model.corrector(t.applies) for name, t in commands.items()}
    assert handlers["tweeter/command"] == model.apply_hbdm and handlers["m1/command"] == model.apply_m1


def test_a_command_topic_for_no_corrector_is_refused_by_name(tmp_path):
    with pytest.raises(InputError, match=re.escape("topic tweeter/command: applies must be one of the telescope's "
                                                   "correctors m1, hbdm, got 'tertiary'")):
        _copy_with(tmp_path, **{"tweeter/command": {
            "type": "wavedriver_msgs/msg/ActuatorCommand", "producer": "external", "consumers": ["telescope"],
            "applies": "tertiary"}})


def test_roles_name_the_clock_owner_the_recorder_and_the_analysed_topics():
    graph = manifest.load()
    assert graph.role("clock").name == "telescope" and graph.role("recorder").name == "recorder"
    assert graph.status_topic().name == "run_status" and graph.role_topic("scenario").name == "scenario"
    diagnostics = graph.role_topic("diagnostics")
    assert diagnostics.name == "diagnostics" and set(diagnostics.producers) == {n.name for n in graph.nodes}
    assert diagnostics.record and graph.qos[diagnostics.qos].durability == "transient_local"
    assert {r: graph.role_topic(r).name for r in manifest.ANALYSIS_ROLES} == {
        "open_loop": "telescope/disturbance", "closed_loop": "telescope/residual", "m1_error": "telescope/m1_error",
        "ngs_residual": "telescope/ngs_residual", "lgs_measurement": "lgs_wfs/measurement",
        "pl_measurement": "pl_wfs/measurement", "m1_measurement": "m1/measurement", "hbdm_command": "hbdm/command",
        "m1_command": "m1/command"}


def test_a_manifest_without_a_diagnostics_topic_runs_without_reports(tmp_path):
    graph = yaml.safe_load(manifest.default_path().read_text())
    del graph["topics"]["diagnostics"]
    path = tmp_path / "graph.yaml"
    path.write_text(yaml.safe_dump(graph))
    assert manifest.load(path).role_topic("diagnostics") is None
    graph["topics"]["m1/telemetry"]["role"] = "diagnostics"
    graph["topics"]["hbdm/telemetry"]["role"] = "diagnostics"
    twice = tmp_path / "twice.yaml"
    twice.write_text(yaml.safe_dump(graph))
    with pytest.raises(InputError, match="role diagnostics is held by hbdm/telemetry, m1/telemetry; one only"):
        manifest.load(twice)

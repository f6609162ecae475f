"""DDS defaults of every WaveDriver process: loopback discovery and the shipped Fast DDS profile."""
from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from wavedriver_sim.graph import dds_env
from wavedriver_sim.graph.launch import plan

pytestmark = pytest.mark.unit

NS = {"f": "http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles"}


def test_defaults_name_loopback_discovery_and_the_shipped_profile():
    env = dds_env.apply_defaults({})
    assert env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    profile = ET.parse(Path(env[dds_env.FASTDDS_PROFILE_VAR])).getroot()
    participant = profile.find("f:participant[@is_default_profile='true']", NS)
    writer = profile.find("f:data_writer[@is_default_profile='true']", NS)
    period = participant.find(".//f:initialAnnouncements/f:period/f:nanosec", NS)
    heartbeat = writer.find("f:times/f:heartbeatPeriod/f:nanosec", NS)
    assert int(period.text) == int(heartbeat.text) == 100_000_000


def test_a_value_the_user_set_wins():
    env = dds_env.apply_defaults({"ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET", dds_env.FASTDDS_PROFILE_VAR: "/mine.xml"})
    assert env == {"ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET", dds_env.FASTDDS_PROFILE_VAR: "/mine.xml"}


def test_the_launchers_children_get_the_defaults(monkeypatch):
    monkeypatch.delenv(dds_env.FASTDDS_PROFILE_VAR, raising=False)
    env = plan.child_env(7)
    assert env["ROS_DOMAIN_ID"] == "7"
    assert Path(env[dds_env.FASTDDS_PROFILE_VAR]).is_file()

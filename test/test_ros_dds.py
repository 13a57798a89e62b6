"""fflogo's Fast DDS profile: the XML it ships and how the replay selects it."""
from __future__ import annotations

import xml.etree.ElementTree as ET

import pytest

from fflogo_ros import dds

NS = {"f": "http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles"}


def test_bundled_profile_sets_4mb_socket_buffers_on_the_default_participant():
    root = ET.parse(dds.PROFILE).getroot()
    participant = root.find("f:profiles/f:participant", NS)
    assert participant is not None and participant.get("is_default_profile") == "true"
    for tag in ("sendSocketBufferSize", "listenSocketBufferSize"):
        assert int(participant.find(f"f:rtps/f:{tag}", NS).text) == 4 * 1024 * 1024


def test_bundled_is_applied_only_when_no_profile_is_named():
    assert dds.profile_env("bundled", {}) == {"FASTRTPS_DEFAULT_PROFILES_FILE": str(dds.PROFILE)}
    assert dds.profile_env("bundled", {"FASTDDS_DEFAULT_PROFILES_FILE": "/etc/mine.xml"}) == {}
    assert dds.profile_env("bundled", {"FASTRTPS_DEFAULT_PROFILES_FILE": ""}) == {}


def test_none_blanks_both_variables_and_a_path_must_exist(tmp_path):
    assert dds.profile_env("none", {"FASTRTPS_DEFAULT_PROFILES_FILE": "/x.xml"}) == {
        "FASTRTPS_DEFAULT_PROFILES_FILE": "", "FASTDDS_DEFAULT_PROFILES_FILE": ""}
    mine = tmp_path / "mine.xml"
    mine.write_text("<dds/>")
    assert dds.profile_env(str(mine), {})["FASTRTPS_DEFAULT_PROFILES_FILE"] == str(mine.resolve())
    with pytest.raises(ValueError, match="no such file"):
        dds.profile_env(str(tmp_path / "missing.xml"), {})


def test_replay_gives_its_publisher_and_the_node_the_same_profile(tmp_path):
    from fflogo_ros.replay import ReplayOptions, replay_env

    opts = ReplayOptions(bag=tmp_path, out=tmp_path / "out")
    own, env = replay_env(opts, 42, {"PATH": "/bin"})
    assert own == {"FASTRTPS_DEFAULT_PROFILES_FILE": str(dds.PROFILE)}
    assert env["FASTRTPS_DEFAULT_PROFILES_FILE"] == str(dds.PROFILE) and env["ROS_DOMAIN_ID"] == "42"
    assert env["PATH"] == "/bin" and env["ROS_AUTOMATIC_DISCOVERY_RANGE"] == "LOCALHOST"
    opts.fastdds_profile = "none"
    own, env = replay_env(opts, 42, {"FASTRTPS_DEFAULT_PROFILES_FILE": str(dds.PROFILE)})
    assert own["FASTRTPS_DEFAULT_PROFILES_FILE"] == "" == env["FASTRTPS_DEFAULT_PROFILES_FILE"]
    opts.env = {"FASTRTPS_DEFAULT_PROFILES_FILE": "/node/only.xml"}  # an explicit node environment wins
    assert replay_env(opts, 42, {})[1]["FASTRTPS_DEFAULT_PROFILES_FILE"] == "/node/only.xml"

from __future__ import annotations

import pytest

from uav_replay.errors import UsageError
from uav_replay.schemas import ros2
from uav_replay.schemas.contract import DEFAULT_CONTRACT, Role, with_topics
from uav_replay.schemas.records import ROS_RECORDS


def test_every_role_has_exactly_one_stream() -> None:
    roles = [s.role for s in DEFAULT_CONTRACT.streams]
    assert sorted(roles) == sorted(Role)


def test_design_topics_and_rates() -> None:
    c = DEFAULT_CONTRACT
    assert c.spec(Role.RGB_IMAGE).topic == "/iphone/image/compressed" and c.spec(Role.RGB_IMAGE).nominal_hz == 60
    assert c.spec(Role.THERMAL_IMAGE).ros_type == "sensor_msgs/msg/Image" and c.spec(Role.THERMAL_IMAGE).nominal_hz == 30
    assert c.spec(Role.LIDAR).nominal_hz == 40 and c.spec(Role.VICON_DRONE).nominal_hz == 100
    assert c.role_of("/hokuyo/scan") == Role.LIDAR and c.role_of("/nope") is None


def test_every_contract_type_has_a_schema_and_a_record() -> None:
    for s in DEFAULT_CONTRACT.streams:
        text = ros2.schema_text(s.ros_type)
        assert text.splitlines()[0]
        assert s.ros_type in ROS_RECORDS


def test_schema_text_lists_each_dependency_once() -> None:
    text = ros2.schema_text("sensor_msgs/msg/CameraInfo")
    assert text.count("MSG: std_msgs/Header") == 1
    assert text.count("MSG: builtin_interfaces/Time") == 1
    assert "MSG: sensor_msgs/RegionOfInterest" in text


def test_custom_exposure_message_is_ros2_msg_text() -> None:
    text = ros2.definition("uav_replay_msgs/CameraExposure")
    fields = [line.split() for line in text.splitlines() if line.strip() and not line.startswith("#")]
    assert fields == [["std_msgs/Header", "header"], ["float32", "iso"], ["float32", "exposure_time"]]


def test_topic_remap_and_unknown_role() -> None:
    c = with_topics(DEFAULT_CONTRACT, {"rgb_image": "/cam/compressed"})
    assert c.topic(Role.RGB_IMAGE) == "/cam/compressed"
    with pytest.raises(UsageError, match="unknown role 'rgb'"):
        with_topics(DEFAULT_CONTRACT, {"rgb": "/x"})

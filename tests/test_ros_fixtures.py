"""The ROS converter on real third-party recordings (``shared/fixtures/recordings``, read-only).

Every container opens and ``gafdata inspect`` reports what the file holds; every PITFALL/FAIL row of
the fixtures' README gets its handling: QoS mismatch worked around, type names without ``/msg/``
normalised, an empty bag opened, service-event and empty definitions skipped per topic with a warning,
invalid image payloads dropped with a one-line error.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from converters.ros.sources import open_recording
from gaf.cli import main

SHARED = Path(__file__).parents[2] / "shared" / "fixtures" / "recordings"
pytestmark = pytest.mark.skipif(not SHARED.is_dir(), reason="shared/fixtures/recordings is not checked out")


@pytest.fixture(scope="module")
def fx(tmp_path_factory) -> Path:
    """A private copy (sqlite3 files in WAL mode get -shm/-wal files next to them when opened)."""
    dst = tmp_path_factory.mktemp("recordings") / "r"
    shutil.copytree(SHARED, dst)
    for p in dst.rglob("*"):
        p.chmod(0o755 if p.is_dir() else 0o644)
    return dst


def inspect_json(path: Path, capsys) -> dict:
    assert main(["inspect", str(path), "--json"]) == 0
    return json.loads(capsys.readouterr().out)


def topics(report: dict) -> dict[str, dict]:
    return {t["topic"]: t for t in report["topics"]}


@pytest.mark.parametrize("kind", ["mcap", "sqlite3"])
def test_talker_qos_mismatch_is_worked_around(fx, capsys, kind):
    r = inspect_json(fx / f"ros2_rosbag2/talker_{kind}", capsys)
    t = topics(r)
    assert r["container"].startswith(f"ROS 2 bag folder ({kind}")
    assert (t["/topic"]["type"], t["/topic"]["count"]) == ("std_msgs/msg/String", 10)
    assert t["/rosout"]["count"] == 10 and t["/parameter_events"]["count"] == 0
    assert any("QoS" in w for w in r["warnings"])


def test_convert_a_qos_mismatch_yields_all_messages(fx, capsys):
    r = inspect_json(fx / "ros2_rosbag2/convert_a_sqlite3_qos_mismatch", capsys)
    t = topics(r)
    assert t["a_empty"]["count"] == 100 and t["b_basictypes"]["count"] == 50 and r["message_count"] == 150
    assert any("QoS" in w and "a_empty" in w for w in r["warnings"])
    # No embedded definitions and not a standard type: reported per topic, not a dead file.
    assert "no message definition" in t["b_basictypes"]["problem"]


@pytest.mark.parametrize("kind", ["mcap", "sqlite3"])
def test_custom_types_from_embedded_definitions(fx, kind):
    with open_recording(fx / f"ros2_rosbag2/cdr_test_{kind}") as rec:
        assert {n: (t.msgtype, t.count, t.usable) for n, t in rec.topics.items()} == {
            "/array_topic": ("test_msgs/msg/Arrays", 4, True),
            "/test_topic": ("test_msgs/msg/BasicTypes", 3, True),
        }
        msgs = [rec.decode(tp, raw) for tp, _t, raw in rec.messages(list(rec.topics))]
    assert len(msgs) == 7 and all(hasattr(m, "__dataclass_fields__") for m in msgs)


def test_split_bag_reads_every_file(fx, capsys):
    r = inspect_json(fx / "ros2_rosbag2/wbag_split_mcap", capsys)
    assert "5 files" in r["container"] and r["message_count"] == 6074 and len(r["topics"]) == 8
    assert all(t["count"] == t["count_in_summary"] for t in r["topics"])


def test_type_name_without_msg_is_normalised(fx):
    with open_recording(fx / "ros2_rosbag2/test_bag_for_seek_mcap") as rec:
        info = rec.topics["topic1"]
        assert (info.msgtype, info.count, info.usable) == ("test_msgs/msg/BasicTypes", 5, True)
        assert len([rec.decode("topic1", raw) for _tp, _t, raw in rec.messages(["topic1"])]) == 5


def test_empty_bag_opens(fx, capsys):
    r = inspect_json(fx / "ros2_rosbag2/empty_bag_sqlite3", capsys)
    assert r["message_count"] == 0 and {t["topic"] for t in r["topics"]} == {"/parameter_events", "/rosout"}
    assert r["suggested_mapping"] is None


@pytest.mark.parametrize("name", ["topics_and_services.mcap", "topics_and_services.db3"])
def test_service_event_topics_are_skipped_not_fatal(fx, capsys, name):
    r = inspect_json(fx / "ros2_rosbag2" / name, capsys)
    t = topics(r)
    bad = t["/add_two_ints/_service_event"]
    assert bad["count"] == 6 and "example_interfaces/srv/AddTwoInts_Event" in bad["problem"]
    assert t["/parameter_events"]["count"] == 7 and t["/parameter_events"]["problem"] is None
    assert any("/add_two_ints/_service_event skipped" in w for w in r["warnings"])


@pytest.mark.parametrize("name", ["example.bag", "example-lz4.bag", "example-bz2.bag"])
def test_ros1_turtlesim_legacy_tf_tree(fx, capsys, name):
    r = inspect_json(fx / "rosbag_js" / name, capsys)
    t = topics(r)
    assert r["container"] == "ROS 1 bag" and r["message_count"] == 8647
    assert abs(r["duration_s"] - 21.7) < 0.1
    assert (t["/tf"]["type"], t["/tf"]["count"]) == ("tf/msg/tfMessage", 2688)
    tree = {f["frame"]: (f["parent"], f["static"]) for f in r["tf"]}
    assert tree["turtle1"] == ("world", False) and tree["turtle2"] == ("world", False)
    assert tree["carrot"] == ("turtle1", True) and r["tf_roots"] == ["world"]
    assert r["suggested_mapping"] is None  # no camera in this bag


def test_unsorted_chunks_and_no_messages(fx, capsys):
    with open_recording(fx / "rosbag_js/example-unsorted-chunks.bag") as rec:
        stamps = [t for _tp, t, _raw in rec.messages(list(rec.topics))]
    assert len(stamps) == 3 and stamps == sorted(stamps)
    r = inspect_json(fx / "rosbag_js/no-messages.bag", capsys)
    assert r["message_count"] == 0 and r["topics"] == []


def test_webviz_cube_and_empty_definition(fx, capsys):
    r = inspect_json(fx / "webviz/only-a-cube.bag", capsys)
    assert r["tf"] and topics(r)["/marker_in_parent_frame"]["type"] == "visualization_msgs/msg/Marker"
    r = inspect_json(fx / "webviz/bag-with-empty-message-definition.bag", capsys)
    t = topics(r)["/led_array_status"]
    assert t["count"] == 14 and "empty message definition" in t["problem"]


@pytest.mark.parametrize("kind", ["mcap", "sqlite3"])
def test_rosbags_rs_catalogue_and_invalid_images(fx, capsys, kind, tmp_path):
    path = fx / f"rosbags_rs/test_bag_{kind}"
    r = inspect_json(path, capsys)
    t = topics(r)
    assert len(t) == 94 and all(x["count"] == 2 for x in t.values())
    ci = t["/test/sensor_msgs/camera_info"]["camera_info"]
    assert (ci["width"], ci["height"], ci["K"][0], ci["distortion_model"]) == (640, 480, 525.0, "plumb_bob")
    assert t["/test/sensor_msgs/joint_state"]["joints"].keys() == {"joint1", "joint2", "joint3"}
    tree = {f["frame"]: f["parent"] for f in r["tf"]}
    assert tree["child_frame"] == "test_frame"
    # Its image payloads are deliberately invalid: a clear one-line error, no dataset.
    out = tmp_path / "out"
    rc = main(["convert", str(path), "--out", str(out), "--images"])
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert rc == 1 and "Traceback" not in err and "can be decoded" in err and "/test/sensor_msgs/" in err, err
    assert not out.exists()

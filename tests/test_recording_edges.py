"""Recording edge cases of issue 17: unusable TF samples are skipped or refused by ``max_bad_frames``, and
every reference frame left out of a conversion is listed under "dropped"."""

from __future__ import annotations

import pytest
from ros_recordings import Scene, write_mapping, write_mcap_ros2

from converters.ros.conversion import plan_input
from converters.ros.tf import TFError


class ZeroQuaternionScene(Scene):
    """The /tf messages numbered in ``bad`` carry a zero-length rotation."""

    bad: frozenset[int] = frozenset()

    def events(self):
        k = 0
        for t, topic, typ, fields in super().events():
            if topic == "/tf":
                if k in self.bad:
                    zero = dict.fromkeys("xyzw", 0.0)
                    tfs = [{**x, "transform": {**x["transform"], "rotation": zero}} for x in fields["transforms"]]
                    fields = {**fields, "transforms": tfs}
                k += 1
            yield t, topic, typ, fields


@pytest.mark.parametrize("bad, refused", [(frozenset({5}), False), (frozenset(range(0, 60, 2)), True)])
def test_a_zero_length_tf_quaternion_is_skipped_or_refused(bad, refused, tmp_path):
    scene = ZeroQuaternionScene(n_frames=10)
    scene.bad = bad
    rec = write_mcap_ros2(scene, tmp_path / "r.mcap")
    m = write_mapping(scene, tmp_path / "m.yaml", max_bad_frames=0.1)
    where = r"topic /tf: TF base_link -> ee_link at stamp \d+\.\d{6} s has a zero-length quaternion"
    if refused:
        with pytest.raises(TFError, match=where + r".*more than max_bad_frames=0\.1") as e:
            plan_input(str(rec), str(m), {})
        assert str(rec) in str(e.value) and "\n" not in str(e.value)
        return
    plan = plan_input(str(rec), str(m), {})
    assert any("1 of" in w and "skipped them" in w for w in plan.warnings), plan.warnings
    assert sum(len(ep) for ep in plan.episodes) == 9 and plan.dropped == {"no side frame within the slop": 1}


def test_the_last_frame_is_kept_or_listed_as_dropped(tmp_path):
    # Jitter and the side camera's skew make the common span shorter than 149 frame periods: the last
    # frame used to fall off the sync grid, unlisted.
    scene = Scene(n_frames=150)
    plan = plan_input(
        str(write_mcap_ros2(scene, tmp_path / "r.mcap")), str(write_mapping(scene, tmp_path / "m.yaml")), {}
    )
    written = sum(len(ep) for ep in plan.episodes)
    assert written + sum(plan.dropped.values()) == 150, (written, plan.dropped)
    assert plan.episodes[-1].ordinals["front"][-1] == 149  # the last frame is in the dataset
    # Frames outside the span every stream covers are counted too.
    short = Scene(n_frames=20, skew_ns={"side": 400_000_000}, drop={})
    plan = plan_input(
        str(write_mcap_ros2(short, tmp_path / "s.mcap")), str(write_mapping(short, tmp_path / "n.yaml")), {}
    )
    assert sum(len(ep) for ep in plan.episodes) + sum(plan.dropped.values()) == 20, plan.dropped
    assert any("outside the time every camera and signal covers" in k for k in plan.dropped)

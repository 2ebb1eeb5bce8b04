"""The gripper region's paired gain (render minus static copy at t + dt) and its bootstrap intervals."""

from __future__ import annotations

import pytest
import torch

from gafmodel.evaluation import arm_masks, gripper_gain, paired_difference


def rows(gains_by_episode: dict[int, list[float]]) -> list[dict[str, float]]:
    return [
        {"episode": e, "psnr_future_gripper": 12.0 + g, "psnr_future_gripper_static": 12.0}
        for e, gains in gains_by_episode.items() for g in gains
    ]  # fmt: skip


def test_the_gain_is_the_paired_mean_with_intervals_over_pairs_and_episodes() -> None:
    r = rows({0: [3.0, 3.2, 2.8, 3.1], 1: [1.0, 1.2, 0.8, -0.2]})
    r.append({"episode": 2, "psnr_now": 10.0})  # a pair without the region is left out
    g = gripper_gain(r, n_boot=2000)
    assert g is not None and g["n"] == 8 and g["below_zero"] == 1
    assert g["mean"] == pytest.approx(14.9 / 8)
    assert g["episodes"] == {"0": pytest.approx(3.025), "1": pytest.approx(0.7)}
    lo, hi = g["ci95_pairs"]
    assert lo < g["mean"] < hi and hi - lo < 2.0
    # Two episodes: an episode resample is one of three means, so its interval spans them.
    elo, ehi = g["ci95_episodes"]
    assert elo == pytest.approx(0.7) and ehi == pytest.approx(3.025)


def test_no_region_gives_none() -> None:
    assert gripper_gain([{"episode": 0, "psnr_now": 11.0}]) is None


def test_paired_differences_pair_rows_and_refuse_rows_of_other_pairs() -> None:
    a = [{"episode": 0, "frame": f, "psnr_now": 20.0 + f} for f in range(4)] + [{"episode": 1, "frame": 0}]
    b = [{"episode": 0, "frame": f, "psnr_now": 19.0} for f in range(4)] + [{"episode": 1, "frame": 0}]
    d = paired_difference(a, b, "psnr_now", n_boot=2000)
    assert d is not None and d["n"] == 4 and d["mean"] == pytest.approx(2.5) and d["below_zero"] == 0
    assert d["ci95_pairs"][0] <= 2.5 <= d["ci95_pairs"][1]
    assert paired_difference(a, b, "psnr_future") is None
    with pytest.raises(ValueError, match="not paired"):
        paired_difference(a, list(reversed(b)), "psnr_now")
    with pytest.raises(ValueError, match="differ in length"):
        paired_difference(a, b[:2], "psnr_now")


def test_the_arm_is_the_robot_without_the_gripper_in_the_targets() -> None:
    robot = torch.zeros(2, 3, 4, 4, dtype=torch.bool)
    robot[:, 2, :, :2] = True
    grip = torch.zeros_like(robot)
    grip[:, 2, 0, :] = True
    arm = arm_masks({"robot_masks": robot, "masks": grip}, ["a", "b", "c"], ["c", "b"])
    assert arm is not None and arm.shape == (1, 2, 2, 4, 4)
    assert int(arm[0, 0, 0].sum()) == 6 and int(arm[:, :, 1].sum()) == 0
    assert arm_masks({"masks": grip}, ["a", "b", "c"], ["c"]) is None

"""The gripper region's paired gain (render minus static copy at t + dt) and its bootstrap intervals."""

from __future__ import annotations

import pytest

from gafmodel.evaluation import gripper_gain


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

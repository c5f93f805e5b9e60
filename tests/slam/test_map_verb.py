"""`berth map` end to end on a small bag of synthetic apriltag_msgs detections."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from slam.synthetic import boat_pose_at, observe_frame
from tags.types import TagCornerDetection, TagDetections


def test_map_verb_surveys_tags_from_a_bag_and_writes_the_world(
        tmp_path: Path, layout, camera, rig, capsys) -> None:
    from planning.world import load_world
    from tools.bags import BagWriter
    from tools.cli.main import main

    bag = tmp_path / "run.mcap"
    rng = np.random.default_rng(9)
    with BagWriter(bag) as writer:
        for i in range(120):
            t = i / 4.0
            stamp = int(t * 1e9)
            obs = observe_frame(stamp, boat_pose_at(t), layout, camera, rig, rng, 0.4)
            # berth's convention; the writer stores apriltag_ros's (BL, BR, TR, TL, +0.5 px).
            corners = tuple(TagCornerDetection(o.tag_id, o.corners_px) for o in obs)
            writer.write_apriltag_detections("/tags", TagDetections(stamp, corners,
                                                                    frame_id="cam"))
    out = tmp_path / "surveyed.yaml"
    camera_yaml = Path(__file__).resolve().parents[2] / "datasets" / "pool" / "camera.yaml"
    code = main(["map", str(bag), "--anchor-tags", "1", "2", "--camera", str(camera_yaml),
                 "--out", str(out), "--json"])
    assert code == 0
    summary = json.loads(capsys.readouterr().out)
    assert len(summary["surveyed"]) >= 5
    world = load_world(out)
    for tag_id in summary["surveyed"]:
        error = np.linalg.norm(world.tags.tags[tag_id].T_map_tag.translation()
                               - layout.tags[tag_id].T_map_tag.translation())
        assert error < 0.01, tag_id
        assert world.tags.tags[tag_id].covariance is not None


def test_map_verb_rejects_anchors_missing_from_the_world(tmp_path: Path, capsys) -> None:
    from tools.cli.main import main

    code = main(["map", str(tmp_path / "none.bag"), "--anchor-tags", "777",
                 "--out", str(tmp_path / "o.yaml")])
    assert code == 1
    assert "777" in capsys.readouterr().err

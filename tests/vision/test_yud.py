"""Real photographs (York Urban training half): the corridor VP without a prior, scored as the
data's README says. Asserts the issue's targets; we measure well inside them (see
docs/vision-lines.md), so a failure means a real regression, not noise."""

import numpy as np

from robotd.tools.eval.vp_real import evaluate, load_scenes, robotd_vp, summarise


def test_vanishing_points_on_real_images_meet_the_targets(yud_dir):
    camera, scenes = load_scenes(yud_dir)
    assert len(scenes) == 51
    scores = evaluate(camera, scenes, robotd_vp(camera, direct=True))
    summary = summarise(scenes, scores)
    assert summary["median_deg"] <= 1.0
    assert summary["within_3deg"] >= 0.90
    assert summary["forward_images"] > 10
    assert summary["forward_within_2deg"] >= 0.90
    corridor = [s.forward_deg for s, scene in zip(scores, scenes) if scene.corridor_like]
    assert len(corridor) >= 5
    assert np.all(np.array(corridor) <= 2.0), corridor

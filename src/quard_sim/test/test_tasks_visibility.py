"""What the head camera sees of the target from the start: go_avoid's obstacle hides it."""
import pytest

from quard_sim.tasks.scenes import SceneConfig, make_scene
from quard_sim.tasks.visibility import target_pixels, visible_share


@pytest.mark.parametrize("height, hidden", [(0.35, True), (0.2, False)])
def test_go_avoid_obstacle_taller_than_the_camera_hides_the_target(height, hidden):
    """From the start, facing the target, the default obstacle (0.35 m; the camera is at ~0.30 m)
    leaves nothing of it in view; a 0.2 m one leaves most of it (benchmarks/target_visibility.py)."""
    scene = make_scene("go_avoid", 3, cfg=SceneConfig(obstacle_height=height))
    assert target_pixels(scene, alone=True) > 20
    share = visible_share(scene)
    assert (share == 0) if hidden else (share > 0.5)


def test_a_target_nothing_stands_in_front_of_is_fully_visible():
    assert visible_share(make_scene("go_to", 3)) == pytest.approx(1.0)

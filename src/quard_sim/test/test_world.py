"""World: reset, joint targets, state, cameras, contacts and scene objects."""
import math

import mujoco
import numpy as np
import pytest

from quard_sim.world import World


def _add_box(spec: mujoco.MjSpec) -> None:
    body = spec.worldbody.add_body(name="red_cube", pos=[1.0, 0.0, 0.1])
    body.add_geom(name="red_cube_geom", type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.1, 0.1, 0.1],
                  rgba=[0.9, 0.1, 0.1, 1])
    ball = spec.worldbody.add_body(name="ball", pos=[0.0, 2.0, 0.1])
    ball.add_freejoint()
    ball.add_geom(name="ball_geom", type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[0.1], rgba=[0, 0, 1, 1])


@pytest.fixture(scope="module")
def world():
    w = World(add_objects=_add_box, image_size=(96, 128))
    yield w
    w.close()


def test_reset_stands_at_pose_and_time_zero(world):
    world.reset(base_xy_yaw=(0.5, -0.3, math.pi / 2))
    bs = world.base_state()
    assert world.time == 0.0
    assert np.allclose(bs.pos[:2], (0.5, -0.3), atol=0.03)
    assert abs(bs.yaw - math.pi / 2) < 0.03
    assert 0.22 < bs.pos[2] < 0.32
    assert not world.fallen()
    assert world.foot_contacts().all()
    # holding the stand pose keeps it standing
    world.set_joint_targets(world.STAND_Q)
    world.step(500)
    assert abs(world.time - 1.0) < 1e-9
    assert not world.fallen()
    assert np.allclose(world.base_state().pos[:2], (0.5, -0.3), atol=0.03)


def test_settle_freezes_scene_objects(world):
    world.reset()
    assert np.allclose(world.body_xy("ball"), (0.0, 2.0), atol=1e-6)
    with pytest.raises(KeyError):
        world.body_xy("no_such_body")


def test_base_velocity_frames_agree(world):
    world.reset(base_xy_yaw=(0, 0, math.pi / 2))
    world.data.qvel[0:3] = (0.0, 1.0, 0.0)    # world +y = body +x after a 90 degree yaw
    bs = world.base_state()
    assert np.allclose(bs.lin_vel_body, (1.0, 0.0, 0.0), atol=0.05)


def test_joint_targets_are_clipped_and_checked(world):
    world.reset()
    world.set_joint_targets(np.full(12, 10.0))
    lo, hi = world.model.jnt_range[1:13].T     # the trunk free joint is joint 0
    assert np.all(world.data.ctrl <= hi + 1e-9)
    with pytest.raises(ValueError):
        world.set_joint_targets(np.zeros(11))
    with pytest.raises(ValueError):
        world.set_joint_targets(np.full(12, np.nan))
    assert len(world.JOINT_NAMES) == 12 and world.JOINT_NAMES[0] == "FL_hip_joint"
    assert world.joint_pos().shape == (12,) and world.joint_vel().shape == (12,)


def test_cameras_give_images_of_declared_size(world):
    world.reset()
    head = world.render("head")
    assert head.shape == (96, 128, 3) and head.dtype == np.uint8
    assert head.std() > 5                      # not blank
    big = world.render("chase", size=(120, 160))
    assert big.shape == (120, 160, 3) and big.std() > 5
    assert world.render("top").shape == (96, 128, 3)
    with pytest.raises(ValueError):
        world.render("belly")
    with pytest.raises(ValueError):
        world.render("head", size=(4000, 4000))


def test_head_camera_sees_a_red_box_ahead(world):
    world.reset()
    img = world.render("head").astype(int)
    red = (img[..., 0] > 150) & (img[..., 1] < 80) & (img[..., 2] < 80)
    assert red.sum() > 20
    world.reset(base_xy_yaw=(0, 0, math.pi))   # turned away: no red
    img = world.render("head").astype(int)
    red = (img[..., 0] > 150) & (img[..., 1] < 80) & (img[..., 2] < 80)
    assert red.sum() == 0


def test_head_pixels_of_counts_what_the_camera_sees_of_a_body(world):
    """The segmentation count agrees with the colour of the RGB frame, and is 0 when turned away."""
    world.reset()
    img = world.render("head").astype(int)
    red = ((img[..., 0] > 150) & (img[..., 1] < 80) & (img[..., 2] < 80)).sum()
    n = world.head_pixels_of("red_cube")
    assert n > 20 and abs(n - red) <= 0.2 * n      # edges blend with the floor in RGB
    assert world.head_pixels_of("red_cube_geom") == n
    seg = world.head_segmentation()
    assert seg.shape == world.image_size and (seg[0] == -1).all()          # the top row is sky
    # one renderer serves both: the frame after a segmentation render is the RGB one again
    np.testing.assert_array_equal(world.render("head"), img.astype(np.uint8))
    assert (seg[-1] == world.model.geom("floor").id).all()                  # the bottom row floor
    world.reset(base_xy_yaw=(0, 0, math.pi))
    assert world.head_pixels_of("red_cube") == 0
    with pytest.raises(KeyError):
        world.head_pixels_of("no_such_body")


def test_renderers_sharing_a_gl_context_draw_what_mujocos_own_renderer_draws():
    """Worlds alive at once share this thread's GL context (SharedGLRenderer): each still draws
    its own scene, pixel for pixel as a mujoco.Renderer with a context of its own, in any order,
    and closing one leaves the others drawing."""
    def _add_green(spec):
        spec.worldbody.add_body(name="g", pos=[1.0, 0.0, 0.1]).add_geom(
            type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[0.15], rgba=[0.1, 0.9, 0.1, 1])

    worlds = [World(add_objects=_add_box, image_size=(96, 128)), World(add_objects=_add_green, image_size=(96, 128))]
    try:
        for w in worlds:
            w.reset()
        own = []
        for w in worlds:
            with mujoco.Renderer(w.model, 96, 128) as r:
                r.update_scene(w.data, camera="head", scene_option=w._head_opt)
                own.append(r.render())
        assert not np.array_equal(own[0], own[1])
        for w, ref in [(worlds[1], own[1]), (worlds[0], own[0]), (worlds[1], own[1])]:
            np.testing.assert_array_equal(w.render("head"), ref)
        assert worlds[0]._renderers[(96, 128)]._gl_context is worlds[1]._renderers[(96, 128)]._gl_context
        worlds[0].close()
        np.testing.assert_array_equal(worlds[1].render("head"), own[1])
    finally:
        for w in worlds:
            w.close()


def test_geom_contact_and_fallen(world):
    world.reset()
    assert world.geom_contact("FL", "floor")
    assert not world.geom_contact("robot", "red_cube")
    # drop the robot on its back: trunk touches the floor and it counts as fallen
    world.reset(settle=False)
    world.data.qpos[2] = 0.15
    world.data.qpos[3:7] = (0.0, 1.0, 0.0, 0.0)
    world.step(300)
    assert world.fallen()
    assert world.geom_contact("trunk", "floor")
    with pytest.raises(KeyError):
        world.geom_contact("robot", "nothing")


def test_bad_constructor_args():
    with pytest.raises(ValueError):
        World(image_size=(0, 10))
    with pytest.raises(ValueError):
        World(physics_dt=0.5)
    with pytest.raises(TypeError):
        World(add_objects=42)

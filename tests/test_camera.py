"""The camera: labels and pixels from the same geometry, the pose, viewpoint augmentation,
weather on RGB only, supersampling, frame stacks."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import CROSS, force_light, start_on

from ia_bench.camera.renderer import LAMP_RGB, PEDESTRIAN_RGB, VEHICLE_RGB, Camera
from ia_bench.camera.spec import WEATHERS, CameraSpec
from ia_bench.camera.stack import FrameStack
from ia_bench.camera.static import ROAD_RGB, SIDEWALK_RGB
from ia_bench.sim.world import World
from ia_bench.vocab import LightState
from ia_bench.vocab import SemanticClass as C


@pytest.fixture
def scene():
    """The ego on a road, one car 12 m ahead in its lane, its light red and in view, nobody else."""
    world = World(CROSS, {"vehicles": 1, "pedestrians": 0}, {"mode": "train"})
    start_on(world, start="r1c0:E", s=30.0)
    traffic = world.traffic
    traffic.route[0] = [world.route.leg.lane, world.route.next_leg().lane, world.route.next_leg(2).lane]
    traffic.s[0], traffic.speed[0], traffic.desired_speed[0] = 42.0, 0.0, 0.0
    traffic.position, traffic.heading = traffic.poses()
    force_light(world.lights, world.light_ahead()[0], green=False)
    camera = Camera(world, CameraSpec(resolution=288, view_m=40.0, noise=0.0, weathers=("clear",)))
    camera.begin_episode(np.random.default_rng(0))
    return world, camera


def vehicle_mask(camera, rgb, labels):
    colour = VEHICLE_RGB[camera.world.traffic.color[0] % len(VEHICLE_RGB)]
    return labels == C.MOVING_OBSTACLE, np.all(rgb == colour, axis=-1)


def test_a_vehicles_pixels_are_labelled_moving_obstacle(scene):
    world, camera = scene
    rgb, labels = camera.render()
    label_mask, colour_mask = vehicle_mask(camera, rgb, labels)
    area = world.traffic.length[0] * world.traffic.width[0] * camera.px_per_m**2
    assert abs(label_mask.sum() - area) < 0.2 * area  # polygon fills include their edge pixels
    assert np.array_equal(label_mask, colour_mask)  # the same pixels, exactly


def test_every_paint_stands_out_of_the_ground_it_moves_on_by_more_than_the_sensor_noise():
    """A car in the road's grey would be labelled but unseen: a label no encoder can learn."""
    threshold = 5 * CameraSpec().noise
    for paints, grounds in ((VEHICLE_RGB, [ROAD_RGB]), (PEDESTRIAN_RGB, [ROAD_RGB, SIDEWALK_RGB])):
        distance = np.linalg.norm(paints[:, None, :] - np.array(grounds)[None, :, :], axis=-1)  # (paints, grounds)
        assert distance.min() > threshold, paints[distance.min(axis=1) <= threshold]


def test_a_red_lights_pixels_are_red_and_labelled_traffic_light_in_every_weather(scene):
    world, camera = scene
    app, _ = world.light_ahead()
    position, heading = camera.pose()
    col, row = np.round(camera.world_to_pixel(camera.light_xy[app], position, heading)).astype(int)
    assert 0 <= col < camera.size and 0 <= row < camera.size
    for weather in WEATHERS:
        camera.weather.name = weather
        rgb, labels = camera.render()
        assert labels[row, col] == C.TRAFFIC_LIGHT
        assert tuple(rgb[row, col]) == LAMP_RGB[LightState.RED], weather


def test_a_known_pose_gives_a_known_pixel(scene):
    world, camera = scene
    position, heading = camera.pose()
    forward = np.array([np.cos(heading), np.sin(heading)])
    left = np.array([-forward[1], forward[0]])
    cx, cy = camera.centre
    ppm = camera.px_per_m
    assert np.allclose(camera.world_to_pixel(position + 10 * forward, position, heading), (cx, cy - 10 * ppm))
    assert np.allclose(camera.world_to_pixel(position + 5 * left, position, heading), (cx - 5 * ppm, cy))
    _rgb, labels = camera.render()  # and the image agrees: the car is drawn where it projects
    col, row = np.round(camera.world_to_pixel(world.traffic.position[0], position, heading)).astype(int)
    assert labels[row, col] == C.MOVING_OBSTACLE


def test_viewpoint_augmentation_moves_image_and_labels_together(scene):
    _world, camera = scene
    rgb, labels = camera.render()
    moved_rgb, moved_labels = camera.render(lateral=1.0)
    shift = camera.px_per_m  # the camera 1 m to the left: the scene 1 m to the right
    label_before, _colour_before = vehicle_mask(camera, rgb, labels)
    label_after, colour_after = vehicle_mask(camera, moved_rgb, moved_labels)

    def centroid(mask):
        return np.argwhere(mask).mean(axis=0)

    assert centroid(label_after)[1] - centroid(label_before)[1] == pytest.approx(shift, abs=1.0)
    assert np.allclose(centroid(label_after), centroid(colour_after)) and np.array_equal(label_after, colour_after)
    _, turned_labels = camera.render(yaw=np.deg2rad(10))
    assert not np.array_equal(turned_labels, labels)


def test_weather_changes_rgb_never_labels(scene):
    _world, camera = scene
    camera.weather.name = "clear"
    clear_rgb, clear_labels = camera.render()
    for weather in WEATHERS[1:]:
        camera.weather.name = weather
        rgb, labels = camera.render()
        assert np.array_equal(labels, clear_labels), weather
        assert np.abs(rgb.astype(int) - clear_rgb).mean() > 3.0, weather


def mini_camera(world, supersample: int) -> Camera:
    """The mini scale's geometry (96 px for 64 m: 0.67 m per pixel), no noise."""
    camera = Camera(
        world, CameraSpec(resolution=96, view_m=64.0, noise=0.0, weathers=("clear",), supersample=supersample)
    )
    camera.begin_episode(np.random.default_rng(0))
    return camera


def test_supersampling_resolves_lateral_offsets_under_a_pixel(scene):
    world, _ = scene
    assert world.ego.heading == 0.0  # the road runs up the image, along the pixel grid
    offsets = np.linspace(0.0, 0.6, 7)  # 0.1 m = 0.15 px steps, 0.9 px in all
    distinct = {}
    for supersample in (1, 3):
        camera = mini_camera(world, supersample)
        ground = [camera.render(lateral=offset)[0][-8:] for offset in offsets]  # the rows behind the ego: ground only
        distinct[supersample] = len({rows.tobytes() for rows in ground})
    assert distinct[1] <= 2  # nearest neighbour: the whole ground jumps by one pixel, once
    assert distinct[3] >= 4  # a third of a pixel resolved


def test_supersampled_frames_keep_the_geometry_labels_and_texture(scene):
    world, _ = scene
    (rgb_1, labels_1), (rgb_3, labels_3) = mini_camera(world, 1).render(), mini_camera(world, 3).render()

    def car(labels):
        return np.argwhere(labels == C.MOVING_OBSTACLE).mean(axis=0)

    assert np.allclose(car(labels_3), car(labels_1), atol=0.35)  # the same pose, in image pixels
    assert (labels_3 == labels_1).mean() > 0.9  # the rest differ by under a pixel, at class edges
    markings = [np.count_nonzero(labels == C.ROAD_MARKING) for labels in (labels_1, labels_3)]
    assert 0.8 < markings[1] / markings[0] < 1.25  # still one output pixel wide, so still labelled
    road = (labels_1 == C.ROAD) & (labels_3 == C.ROAD)
    spread = [rgb[road].astype(float).std(axis=0).mean() for rgb in (rgb_1, rgb_3)]
    assert 0.7 < spread[1] / spread[0] < 1.3  # the asphalt's grain survives the averaging


def test_static_ground_has_no_holes_where_polygons_overlap(scene):
    world, camera = scene
    town, static = world.town, camera.map
    for lane in town.lanes:  # every lane centre, connectors through the boxes included
        s = np.linspace(0, town.table.length[lane.index], 12)
        xy, _ = town.table.pose(np.full(12, lane.index), s)
        col, row = np.round(static.pixels(xy)).astype(int).T
        assert np.all(np.isin(static.labels[row, col], (C.ROAD, C.ROAD_MARKING))), lane.key


def test_frame_stack_offsets():
    stack = FrameStack((-10, -2, -1, 0))
    stack.reset(np.full((2, 2), 0))
    for t in range(1, 15):
        stack.push(np.full((2, 2), t))
    assert stack.stack()[:, 0, 0].tolist() == [4, 12, 13, 14]


def test_episode_frames_written_to_mp4_read_back(tmp_path):
    import cv2
    import gymnasium as gym

    import ia_bench
    from ia_bench.camera.overlay import write_mp4

    env = gym.make(ia_bench.ENV_ID, town=CROSS, render_mode="rgb_array")
    env.reset(seed=0)
    frames = []
    for _ in range(6):
        env.step(np.array([0.0, 0.5, 0.0], np.float32))
        frames.append(env.render())
    path = write_mp4(frames, tmp_path / "episode.mp4")
    video = cv2.VideoCapture(str(path))
    count = 0
    while video.read()[0]:
        count += 1
    assert count == 6

"""``act3d calibrate`` against the simulator's ground truth, and its refusals of bad input.

The ChArUco board is drawn by OpenCV at test time and put as a texture on a thin box: on the table
(eye-in-hand, the wrist camera) or held by the gripper (eye-to-hand, the front camera; a mocap body kept
rigidly at a fixed offset from the grip site, which is what "held" means to the calibration). The arm is
moved by the simulator's IK to 15 poses; the renders' K and extrinsics are the ground truth.
"""

import json
import time

import numpy as np
import pytest

cv2 = pytest.importorskip("cv2")

from act3d import geometry  # noqa: E402
from act3d.cli import main  # noqa: E402
from act3d.errors import ConfigError, DataError  # noqa: E402
from act3d.real_robot.calibration import (  # noqa: E402
    BoardSpec,
    Calibration,
    View,
    calibrate,
    camera_calibration,
    read_calibration,
    read_views,
    write_calibration,
)

BOARD = BoardSpec()  # the command's default: 7 x 5 squares of 4 cm, DICT_5X5_100
HALF = (BOARD.squares_x * BOARD.square_length / 2, BOARD.squares_y * BOARD.square_length / 2)
SIZE = 512
POSES = 15


def _rot(axis, degrees):
    return geometry.quat_to_matrix(geometry.quat_from_axis_angle(np.array(axis, float), np.radians(degrees)))


def _pose_error(T, T_true):
    """(translation error mm, rotation error degrees) of T against T_true."""
    R = T_true[:3, :3].T @ T[:3, :3]
    return (float(np.linalg.norm(T[:3, 3] - T_true[:3, 3]) * 1000),
            float(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1)))))


def _render_views(tmp_path, setup, seed=0):
    """POSES views of the board for ``setup``; returns (views, K_true, T_true, render seconds)."""
    from act3d.sim.motion.planner import MotionPlanner
    from act3d.sim.world.cameras import CameraRenderer, extrinsics, intrinsics
    from act3d.sim.world.scene import HOME_QPOS, TABLE_TOP_Z, Scene, build_model

    t0 = time.perf_counter()
    png = tmp_path / "board.png"
    cv2.imwrite(str(png), BOARD.board().generateImage((1400, 1000), marginSize=0))
    on_table = np.array([0.55, 0.0, TABLE_TOP_Z + 0.001])
    geom = (f'<geom type="box" size="{HALF[0]} {HALF[1]} 0.001" material="board" contype="0" conaffinity="0" '
            'group="1"/>')
    pos = on_table if setup == "eye-in-hand" else (0, 0, -5)
    xml = (f'<asset><texture name="board" type="2d" file="{png}"/><material name="board" texture="board"/></asset>'
           f'<body name="board" mocap="true" pos="{pos[0]} {pos[1]} {pos[2]}">{geom}</body>')
    scene = Scene(build_model(xml, max_render_size=SIZE))
    scene.reset_robot()
    planner = MotionPlanner(scene)
    board = scene.model.body("board").mocapid[0]
    camera = "front" if setup == "eye-to-hand" else "wrist"
    renderer = CameraRenderer(scene.model, [camera], SIZE, SIZE)
    T_home = geometry.make_transform(*scene.ee_pose())
    T_ee_wrist = geometry.invert_transform(T_home) @ extrinsics(scene.data, "wrist")
    # held board: 5 cm in front of the fingers, 12 cm beyond the grip site, facing along the grip y axis
    T_ee_board = np.eye(4)
    T_ee_board[:3, :3] = np.stack([[1, 0, 0], [0, 0, -1], [0, 1, 0]], axis=1)
    T_ee_board[:3, 3] = (0.0, 0.05, 0.12)
    rng = np.random.default_rng(seed)
    views = []
    detector = cv2.aruco.CharucoDetector(BOARD.board())
    while len(views) < POSES:
        if setup == "eye-to-hand":  # board centre near the front camera, tilted and turned
            R = (_rot([0, 0, 1], rng.uniform(-35, 35)) @ _rot([1, 0, 0], rng.uniform(-30, 30))
                 @ _rot([0, 1, 0], rng.uniform(-45, 10)) @ T_home[:3, :3])
            centre = np.array([rng.uniform(0.7, 0.9), rng.uniform(-0.15, 0.15), rng.uniform(0.0, 0.15)])
            target = geometry.make_transform(centre - R @ T_ee_board[:3, 3], geometry.matrix_to_quat(R))
        else:  # wrist camera 35-50 cm from the board, up to 25 degrees off vertical; the fingers hide the
            # lower middle of the image, so it looks 18 degrees past the board
            tilt, azimuth, distance = np.radians(rng.uniform(0, 25)), rng.uniform(0, 2 * np.pi), rng.uniform(0.35, 0.5)
            eye = on_table + distance * np.array([np.sin(tilt) * np.cos(azimuth), np.sin(tilt) * np.sin(azimuth),
                                                  np.cos(tilt)])
            yaw = np.radians(rng.uniform(-30, 30))
            T_cam = geometry.look_at(eye, on_table + rng.normal(0, 0.02, 3), np.array([-np.sin(yaw), np.cos(yaw), 0]))
            T_cam[:3, :3] = T_cam[:3, :3] @ _rot([1, 0, 0], -18)
            target = T_cam @ geometry.invert_transform(T_ee_wrist)
        q = planner.ik(target[:3, 3], geometry.matrix_to_quat(target[:3, :3]), HOME_QPOS)
        if q is None:
            continue
        scene.data.qpos[scene.arm_qpos] = q
        scene.forward()
        T_base_ee = geometry.make_transform(*scene.ee_pose())
        if setup == "eye-to-hand":
            T_board = T_base_ee @ T_ee_board
            scene.data.mocap_pos[board] = T_board[:3, 3]
            scene.data.mocap_quat[board] = geometry.quat_xyzw_to_wxyz(geometry.matrix_to_quat(T_board[:3, :3]))
            scene.forward()
        rgb = renderer.render(scene.data)[camera].rgb
        image = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)
        _, ids, _, _ = detector.detectBoard(image)
        if ids is not None and len(ids) >= 12:  # an operator retakes a shot that shows little of the board
            views.append(View(f"{len(views):03d}.png", image, T_base_ee))
    K = intrinsics(scene.model, camera, SIZE, SIZE)
    T_true = extrinsics(scene.data, "front") if setup == "eye-to-hand" else T_ee_wrist
    renderer.close()
    return views, K, T_true, time.perf_counter() - t0


def _write_folder(folder, views):
    folder.mkdir()
    poses = {}
    for v in views:
        cv2.imwrite(str(folder / v.name), v.image)
        q = geometry.matrix_to_quat(v.T_base_ee[:3, :3])
        poses[v.name] = {"position": v.T_base_ee[:3, 3].tolist(), "quat": q.tolist()}
    (folder / "poses.json").write_text(json.dumps(poses))
    return folder


@pytest.fixture(scope="module")
def sim(tmp_path_factory):
    """setup -> (views, K_true, T_true, seconds to render)."""
    pytest.importorskip("mujoco")
    return {s: _render_views(tmp_path_factory.mktemp(s), s) for s in ("eye-to-hand", "eye-in-hand")}


def test_front_camera_eye_to_hand_through_the_command(sim, tmp_path, capsys):
    views, K_true, T_true, _ = sim["eye-to-hand"]
    folder = _write_folder(tmp_path / "front", views)
    t0 = time.perf_counter()
    assert main(["calibrate", str(folder), "--camera", "front", "--setup", "eye-to-hand"]) == 0
    seconds = time.perf_counter() - t0
    K, T = camera_calibration(folder / "calibration.json")
    mm, deg = _pose_error(T, T_true)
    assert "reprojection RMS" in capsys.readouterr().out
    with capsys.disabled():
        print(f"\nfront eye-to-hand, intrinsics calibrated: {mm:.2f} mm {deg:.3f} deg, fx error "
              f"{K[0, 0] - K_true[0, 0]:+.2f} px, command {seconds:.2f} s")
    assert mm < 5 and deg < 0.5
    calib = read_calibration(folder / "calibration.json")
    assert calib.camera == "front" and calib.intrinsics == "calibrated" and calib.image_size == (SIZE, SIZE)
    assert len(calib.reprojection_px) == POSES


@pytest.mark.parametrize("given_K", [True, False])
def test_wrist_camera_eye_in_hand(sim, given_K):
    views, K_true, T_true, _ = sim["eye-in-hand"]
    t0 = time.perf_counter()
    calib = calibrate(views, "eye-in-hand", "wrist", BOARD, K_true if given_K else None)
    seconds = time.perf_counter() - t0
    mm, deg = _pose_error(calib.T, T_true)
    print(f"wrist eye-in-hand, intrinsics {calib.intrinsics}: {mm:.2f} mm {deg:.3f} deg, "
          f"RMS {calib.rms_reprojection_px:.3f} px, calibration {seconds:.2f} s")
    assert mm < 5 and deg < 0.5
    # what the client gives camera_view: T_base_camera at the current end-effector pose
    T_base_ee = views[0].T_base_ee
    T = calib.extrinsics(T_base_ee[:3, 3], geometry.matrix_to_quat(T_base_ee[:3, :3]))
    assert np.allclose(T, T_base_ee @ calib.T)


def test_a_poor_result_is_refused_naming_the_bad_images(sim):
    views, K_true, _, _ = sim["eye-to-hand"]
    bad = [View(v.name, v.image, geometry.make_transform([0.0, 0.03, 0.0], [0, 0, 0, 1]) @ v.T_base_ee)
           if i in (3, 7) else v for i, v in enumerate(views)]  # two poses 3 cm off: robot and camera out of step
    with pytest.raises(DataError, match=r"^front: reprojection error above 2.0 px") as err:
        calibrate(bad, "eye-to-hand", "front", BOARD, K_true)
    named = str(err.value).split(" images: ")[1].split(", ")
    assert {n.split()[0] for n in named[:2]} == {"003.png", "007.png"}  # the worst first
    assert "\n" not in str(err.value)


# -- bad input: no simulator needed ----------------------------------------------------------------


def _blank_folder(tmp_path, n_images, n_poses):
    folder = tmp_path / "shots"
    folder.mkdir()
    for i in range(n_images):
        cv2.imwrite(str(folder / f"{i:03d}.png"), np.full((48, 64), 200, np.uint8))
    poses = {f"{i:03d}.png": {"position": [0.5, 0.0, 0.3], "quat": [1.0, 0.0, 0.0, 0.0]} for i in range(n_poses)}
    (folder / "poses.json").write_text(json.dumps(poses))
    return folder


def test_an_image_without_a_pose_is_named(tmp_path):
    folder = _blank_folder(tmp_path, 6, 5)
    with pytest.raises(DataError, match=r"005\.png: no pose in the poses file"):
        read_views(folder)


def test_a_pose_without_an_image_is_named(tmp_path):
    folder = _blank_folder(tmp_path, 5, 6)
    with pytest.raises(DataError, match=r"005\.png: in the poses file but no such image"):
        read_views(folder)


def test_an_unreadable_image_is_named(tmp_path):
    folder = _blank_folder(tmp_path, 5, 5)
    (folder / "002.png").write_bytes(b"not a png")
    with pytest.raises(DataError, match=r"002\.png: not a readable image"):
        read_views(folder)


def test_an_image_of_another_size_is_named(tmp_path):
    folder = _blank_folder(tmp_path, 5, 5)
    cv2.imwrite(str(folder / "003.png"), np.full((40, 64), 200, np.uint8))
    with pytest.raises(DataError, match=r"^003\.png: image size 64x40 differs from the first image's 64x48"):
        calibrate(read_views(folder), "eye-in-hand", "wrist")


def test_a_malformed_pose_is_named(tmp_path):
    folder = _blank_folder(tmp_path, 5, 5)
    poses = json.loads((folder / "poses.json").read_text())
    poses["001.png"]["quat"] = [1.0, 2.0, 0.0, 0.0]
    (folder / "poses.json").write_text(json.dumps(poses))
    with pytest.raises(DataError, match=r"poses\.json: 001\.png\.quat: expected a unit quaternion"):
        read_views(folder)


def test_too_few_boards_names_the_images_without_one(tmp_path, capsys):
    folder = _blank_folder(tmp_path, 5, 5)
    assert main(["calibrate", str(folder), "--camera", "front", "--setup", "eye-to-hand"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("act3d calibrate: error: front: the board (7x5 DICT_5X5_100) is found in 0 of 5 images")
    assert "000.png, 001.png, 002.png, 003.png, 004.png" in err and "\n" not in err


def test_bad_board_geometry_names_the_field():
    with pytest.raises(ConfigError, match=r"^board\.marker_length"):
        BoardSpec(marker_length=0.05)
    with pytest.raises(ConfigError, match=r"^board\.dictionary"):
        BoardSpec(dictionary="DICT_9X9_1").board()


def test_calibration_file_round_trip_and_malformed_fields(tmp_path):
    T = geometry.make_transform([1.0, 0.1, 0.5], geometry.matrix_to_quat(_rot([0, 1, 0], 120)))
    written = Calibration(camera="front", setup="eye-to-hand", K=np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]]),
                          T=T, image_size=(640, 480), T_board=np.eye(4), intrinsics="given", method="park",
                          board=BOARD, reprojection_px={"000.png": 0.3}, pnp_reprojection_px={"000.png": 0.2},
                          residual_mm={"000.png": 0.5}, residual_deg={"000.png": 0.05})
    path = tmp_path / "front.json"
    write_calibration(path, written)
    K, T_read = camera_calibration(path)
    assert np.allclose(K, written.K) and np.allclose(T_read, T)
    doc = json.loads(path.read_text())
    doc["T_base_camera"][0][0] = 3.0
    path.write_text(json.dumps(doc))
    with pytest.raises(DataError, match=r"front\.json: T_base_camera: not a rigid transform"):
        camera_calibration(path)
    del doc["K"]
    path.write_text(json.dumps(doc))
    with pytest.raises(DataError, match=r"front\.json: K: missing"):
        camera_calibration(path)
    written.setup = "eye-in-hand"
    write_calibration(path, written)
    with pytest.raises(ConfigError, match=r"^front: an eye-in-hand calibration needs the end-effector pose"):
        camera_calibration(path)

"""``act3d calibrate FOLDER``: a camera's hand-eye calibration from ChArUco board images
(see :mod:`act3d.real_robot.calibration`).

    act3d calibrate FOLDER --camera front --setup eye-to-hand [--intrinsics FX FY CX CY] [--out FILE]

FOLDER holds the board images (``*.png``) and ``poses.json``: image file name -> the end-effector pose at
which it was taken, ``{"000.png": {"position": [x, y, z], "quat": [x, y, z, w]}, ...}`` (metres, xyzw, robot
base frame). Writes the calibration file (default FOLDER/calibration.json) and prints the per-image errors.
"""

from __future__ import annotations

import argparse
from pathlib import Path


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "calibrate", help="hand-eye calibration of one camera from ChArUco board images and robot poses",
        epilog="eye-to-hand: a fixed camera, the board held by the gripper (-> T_base_camera); eye-in-hand: the "
               "wrist camera, the board fixed on the table (-> T_ee_camera). Board: OpenCV's ChArUco layout "
               "(cv2.aruco.CharucoBoard(...).generateImage), printed flat, squares measured.")
    p.add_argument("folder", help="folder of board images (*.png) with poses.json")
    p.add_argument("--camera", required=True, help="camera name, as the robot's observations name it")
    p.add_argument("--setup", required=True, choices=("eye-to-hand", "eye-in-hand"),
                   help="eye-to-hand: a fixed camera, board on the gripper; eye-in-hand: the wrist camera, board on "
                        "the table")
    p.add_argument("--poses", help="poses file (default FOLDER/poses.json)")
    p.add_argument("--out", help="calibration file to write (default FOLDER/calibration.json)")
    p.add_argument("--intrinsics", type=float, nargs=4, metavar=("FX", "FY", "CX", "CY"),
                   help="the sensor's pinhole intrinsics in pixels (default: fitted to the board images)")
    p.add_argument("--squares-x", type=int, default=7, help="board squares along x (default 7)")
    p.add_argument("--squares-y", type=int, default=5, help="board squares along y (default 5)")
    p.add_argument("--square-length", type=float, default=0.04, help="printed square side, metres (default 0.04)")
    p.add_argument("--marker-length", type=float, default=0.03, help="printed marker side, metres (default 0.03)")
    p.add_argument("--dictionary", default="DICT_5X5_100", help="ArUco dictionary (default DICT_5X5_100)")
    p.add_argument("--min-views", type=int, default=5, help="images that must show the board (default 5)")
    p.add_argument("--max-error-px", type=float, default=2.0,
                   help="refuse the result if an image's reprojection error exceeds this, pixels (default 2)")
    p.set_defaults(func=_calibrate)


def _calibrate(args: argparse.Namespace) -> int:
    import numpy as np

    from act3d.real_robot.calibration import BoardSpec, calibrate, read_views, write_calibration

    board = BoardSpec(args.squares_x, args.squares_y, args.square_length, args.marker_length, args.dictionary)
    K = None
    if args.intrinsics:
        fx, fy, cx, cy = args.intrinsics
        K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    views = read_views(args.folder, args.poses)
    calib = calibrate(views, args.setup, args.camera, board, K, args.min_views, args.max_error_px)
    out = Path(args.out) if args.out else Path(args.folder) / "calibration.json"
    write_calibration(out, calib)
    print(f"{'image':<24} {'reproj px':>9} {'pnp px':>7} {'resid mm':>8} {'resid deg':>9}")
    for name, px in calib.reprojection_px.items():
        print(f"{name:<24} {px:9.3f} {calib.pnp_reprojection_px[name]:7.3f} {calib.residual_mm[name]:8.2f} "
              f"{calib.residual_deg[name]:9.3f}")
    key = "T_base_camera" if calib.setup == "eye-to-hand" else "T_ee_camera"
    print(f"{args.camera} ({args.setup}, intrinsics {calib.intrinsics}, {calib.method}): {len(calib.reprojection_px)} "
          f"of {len(views)} images, reprojection RMS {calib.rms_reprojection_px:.3f} px")
    print(f"K = {np.round(calib.K, 2).tolist()}")
    print(f"{key} = {np.round(calib.T, 5).tolist()}")
    print(f"wrote {out}")
    return 0

"""Calibrate the stereo camera with OpenCV from chessboard views and write DIR/rig.json.

Rendered (default): --views pairs of the chessboard target through the camera preset
--camera, then findChessboardCornersSB + cornerSubPix, calibrateCamera per eye and
stereoCalibrate; rig.json also records the errors against the true rig the scene rendered
with. --images FOLDER calibrates a folder of your own pairs instead (left_000.png with
right_000.png, left_001.png with right_001.png, ...: the same digits pair a left image with
its right one; png, jpg, bmp or tif), printed with the 9x6 inner-corner board of
assets/chessboard.xml (or --board-cols/--board-rows/--square-m). Writes DIR/rig.json (left,
right: camera_matrix, dist_coeffs, rms_px; baseline_m, R, T, stereo_rms_px, views_used,
width, height) and DIR/calibration.png (corner coverage per eye, per-view reprojection
errors). StereoRig.load(DIR/rig.json, xc=..., cam_height=...) reads it; so do
EnvConfig(calibration=...) and `stereo-soccer reproduce --calibration`.
"""
from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path


def main(argv=None, prog=None) -> int:
    from sim.camera import PRESETS

    ap = argparse.ArgumentParser(prog=prog, description=__doc__,
                                 formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    ap.add_argument("--out", required=True, type=Path, help="output directory")
    ap.add_argument("--camera", default="robot_qvga",
                    help=f"camera preset that renders the views: {', '.join(PRESETS)}")
    ap.add_argument("--views", type=int, default=40, help="rendered stereo pairs")
    ap.add_argument("--seed", type=int, default=0, help="seed of the board poses and noise")
    ap.add_argument("--hand-speed", type=float, default=0.0, metavar="M_PER_S",
                    help="rendered: the board is hand-held, moving up to this speed in each "
                         "view (exposure blur, rolling shutter, the eyes' time offset act)")
    ap.add_argument("--images", type=Path, default=None, metavar="FOLDER",
                    help="calibrate the pairs in FOLDER (left_<n>.png / right_<n>.png) "
                         "instead of rendering")
    ap.add_argument("--board-cols", type=int, default=None,
                    help="inner corners along the board's long side (default: the asset's)")
    ap.add_argument("--board-rows", type=int, default=None,
                    help="inner corners along its short side (default: the asset's)")
    ap.add_argument("--square-m", type=float, default=None,
                    help="square size in metres (default: the asset's)")
    ap.add_argument("--tangential", action="store_true",
                    help="also estimate the tangential distortion p1, p2")
    ap.add_argument("--save-images", action="store_true",
                    help="also write the rendered pairs to DIR/images/ (the --images layout)")
    ap.add_argument("--quiet", action="store_true", help="no progress bar")
    args = ap.parse_args(argv)

    from sim import rig_calibration as rc

    command = "stereo-soccer calibrate " + " ".join(
        shlex.quote(a) for a in (sys.argv[1:] if argv is None else argv))
    try:
        board = rc.load_board()
        if args.board_cols or args.board_rows or args.square_m:
            cols, rows = board.inner_corners
            board = rc.Chessboard((args.board_cols or cols, args.board_rows or rows),
                                  args.square_m or board.square_m, board.border_m)
        extra = {"command": command}
        if args.images is not None:
            pairs = rc.load_pairs(args.images)
            extra["source"] = {"images": str(args.images), "pairs": len(pairs)}
            calib = rc.calibrate_pairs(pairs, board, tangential=args.tangential)
        else:
            if args.camera not in PRESETS:
                raise ValueError(f"--camera: unknown preset {args.camera!r}; presets: "
                                 f"{', '.join(PRESETS)}")
            if board != rc.load_board():
                raise ValueError("--board-cols/--board-rows/--square-m describe a printed "
                                 "board (--images); the rendered target is the asset's")
            session = _render(rc, args)
            calib = rc.calibrate_session(session, tangential=args.tangential)
            extra["source"] = {"camera": args.camera, "views": args.views, "seed": args.seed,
                               "hand_speed_mps": args.hand_speed}
            extra["errors_vs_true_rig"] = rc.compare(calib, session.rig)
            if args.save_images:
                rc.save_pairs(session.pairs, args.out / "images")
    except ValueError as err:
        print(f"{ap.prog}: error: {err}", file=sys.stderr)
        return 2
    data = rc.write_outputs(calib, args.out, extra=extra)
    print(f"{len(calib.views_used)} views: RMS left {calib.left.rms_px:.3f}, right "
          f"{calib.right.rms_px:.3f}, stereo {calib.stereo_rms_px:.3f} px; baseline "
          f"{1000 * calib.baseline_m:.3f} mm", file=sys.stderr)
    if "errors_vs_true_rig" in data:
        e = data["errors_vs_true_rig"]
        print(f"against the true rig: focal {100 * e['focal_rel']:.3f} %, principal point "
              f"{e['principal_px']:.3f} px, k1 {e['k1']:.4f}, baseline "
              f"{100 * e['baseline_rel']:.3f} %", file=sys.stderr)
    print(f"wrote {args.out}/rig.json and calibration.png", file=sys.stderr)
    return 0


def _render(rc, args):
    """The rendered session, with a progress bar unless --quiet."""
    if args.quiet:
        return rc.render_session(args.camera, args.views, args.seed,
                                 hand_speed_mps=args.hand_speed)
    from tqdm import tqdm
    with tqdm(total=args.views, desc="rendering", unit="pair", file=sys.stderr) as bar:
        return rc.render_session(args.camera, args.views, args.seed,
                                 hand_speed_mps=args.hand_speed, progress=bar.update)


if __name__ == "__main__":
    sys.exit(main())

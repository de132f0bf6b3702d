"""`vkeyboard fit SEQ.npz` and `vkeyboard fit-frame DEPTH.png`: the fitter and its figures."""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("fit", help="track both hands through a sequence file and report the fitting figures",
                       description="Fit the hand model to every frame of a sequence (.npz) and report the "
                                   "paper's fitting error (eq. 11), fingertip errors against ground truth, "
                                   "speed and lost frames.")
    p.add_argument("sequence", help="sequence file (.npz) from `vkeyboard simulate` or `vkeyboard record`")
    p.add_argument("--solver", choices=["pmf", "lm"], default="lm",
                   help="pmf: the paper's physics-based fitting; lm: ours (default)")
    p.add_argument("--frames", type=int, default=None, help="fit only the first N frames")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run_fit)

    f = sub.add_parser("fit-frame", help="fit the model to one real depth image from its point cloud alone")
    f.add_argument("depth", help="16-bit depth PNG")
    f.add_argument("--fx", type=float, required=True)
    f.add_argument("--fy", type=float, required=True)
    f.add_argument("--cx", type=float, required=True)
    f.add_argument("--cy", type=float, required=True)
    f.add_argument("--depth-unit-mm", type=float, required=True, help="millimetres per raw unit (SR305: 0.125)")
    f.add_argument("--side", choices=["right", "left"], default="right")
    f.add_argument("--background", help="16-bit PNG of the scene without the hand (same units)")
    f.add_argument("--json", action="store_true")
    f.add_argument("--overlay", help="write a PNG with the fitted skin's outline and fingertips on the depth")
    f.add_argument("--seed", type=int, default=0)
    f.set_defaults(func=run_fit_frame)


def run_fit(args: argparse.Namespace) -> int:
    from ..fitrun import fit_sequence
    from ..progress import progress_bar
    from ..sequence import read_sequence

    if args.frames is not None and args.frames < 1:
        raise ValueError(f"--frames must be >= 1, got {args.frames}")
    seq = read_sequence(args.sequence, mmap=True)
    try:
        figures = fit_sequence(seq, args.solver, max_frames=args.frames, seed=args.seed,
                               progress=None if args.json else progress_bar(f"fit ({args.solver})"))
    finally:
        seq.close()
    if args.json:
        print(json.dumps(figures))
        return 0
    print(f"{figures['frames']} frames, solver {figures['solver']}")
    print(f"  fitting error (eq. 11): {figures['residual_mm_mean']} mm mean")
    if "fingertip_err_mm_mean" in figures:
        print(f"  fingertip error: {figures['fingertip_err_mm_mean']} mm mean, {figures['fingertip_err_mm_p95']} mm p95")
    print(f"  {figures['ms_per_frame_median']} ms per frame (median; {figures['fit_ms_per_frame_median']} ms of it "
          f"fitting), {figures['iterations_mean']} iterations per hand")
    print(f"  lost frames: {figures['lost_frames']}; hand scale: {figures['hand_scale']}, "
          f"width: {figures.get('hand_width')}")
    if figures.get("hand_finger_length"):
        print(f"  finger lengths (thumb to little): {figures['hand_finger_length']}")
    return 0


def _read_png(path: str, what: str) -> np.ndarray:
    import cv2

    from ..errors import UserError

    if not Path(path).is_file():
        raise UserError(f"{path}: no such file ({what})")
    img = cv2.imread(path, cv2.IMREAD_ANYDEPTH)
    if img is None or img.ndim != 2:
        raise UserError(f"{path}: not a single-channel depth PNG ({what})")
    return img


def run_fit_frame(args: argparse.Namespace) -> int:
    from ..fitrun import fit_frame
    from ..preview import depth_to_color, draw_points, write_png

    for name in ("fx", "fy", "depth_unit_mm"):
        if not getattr(args, name) > 0:
            raise ValueError(f"--{name.replace('_', '-')} must be > 0")
    unit = args.depth_unit_mm / 1000.0
    depth = _read_png(args.depth, "depth image").astype(np.float32) * np.float32(unit)
    bg = None
    if args.background:
        bg = _read_png(args.background, "background").astype(np.float32) * np.float32(unit)
        if bg.shape != depth.shape:
            raise ValueError(f"--background {args.background}: shape {bg.shape} differs from the depth's {depth.shape}")
    K = np.array([[args.fx, 0, args.cx], [0, args.fy, args.cy], [0, 0, 1.0]])
    res = fit_frame(depth, K, args.side, bg, seed=args.seed)
    st, model, obs = res.pop("_state"), res.pop("_model"), res.pop("_observation")
    if args.overlay:
        import cv2

        img = depth_to_color(depth)
        V = st.scale * (model.vertices(st.q) - st.q[:3]) + st.q[:3]
        uv = V[:, :2] / V[:, 2:] * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]
        mask = np.zeros(depth.shape, np.uint8)
        for tri in model.faces:
            cv2.fillConvexPoly(mask, np.rint(uv[tri]).astype(np.int32), 255)
        contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        cv2.drawContours(img, contours, -1, (255, 255, 255), 1)
        tips = st.fingertips[:, :2] / st.fingertips[:, 2:] * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]
        draw_points(img, tips, (255, 0, 255), radius=4)
        write_png(args.overlay, img)
    if args.json:
        print(json.dumps(res))
    else:
        print(f"fitted {args.side} hand: {res['residual_mm']} mm fitting error, {res['iterations']} iterations, "
              f"{res['ms']} ms, confidence {res['confidence']}")
        for name, tip in zip(("thumb", "index", "middle", "ring", "little"), res["fingertips_mm"]):
            print(f"  {name:6s} tip at {tip} mm")
    return 0

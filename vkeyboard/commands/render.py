"""`vkeyboard render`: one depth image of the hand model in a named pose."""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("render", help="render the hand model in a named pose to a 16-bit depth PNG and a preview",
                       description="Render the hand model, palm towards a 640x480 depth camera at 45 cm, "
                                   "to a 16-bit PNG in millimetres and a coloured preview PNG beside it.")
    p.add_argument("--pose", default="rest", choices=["rest", "fist", "spread", "point"])
    p.add_argument("--side", default="right", choices=["right", "left"])
    p.add_argument("--noise", default="none", choices=["none", "default", "high"],
                   help="structured-light sensor model applied to the image (default: none)")
    p.add_argument("--distance-mm", type=float, default=450.0, help="camera to palm distance")
    p.add_argument("--seed", type=int, default=0, help="seed of the sensor noise")
    p.add_argument("--out", required=True, help="output depth PNG (millimetres, 16 bit)")
    p.set_defaults(func=run)


def preview_path(out: Path) -> Path:
    """Where the coloured preview of OUT.png goes: OUT-preview.png beside it."""
    return out.with_name(out.stem + "-preview.png")


def run(args: argparse.Namespace) -> int:
    from handfit import HandModel
    from handfit.poses import named_pose
    from handfit.render import render
    from handfit.sensor import SensorNoise, apply_sensor

    from ..preview import depth_to_color, write_png, write_depth_png_mm

    if not 150.0 <= args.distance_mm <= 1500.0:
        raise ValueError(f"--distance-mm must be within 150..1500, got {args.distance_mm}")
    model = HandModel.load(args.side)
    q = named_pose(model, args.pose)
    # Palm towards the camera, fingers up in the image: palm y -> -y_cam, palm z (back) -> +z_cam.
    palm2cam = np.eye(4)
    palm2cam[:3, :3] = np.array([[-1.0, 0, 0], [0, -1.0, 0], [0, 0, 1.0]])
    palm2cam[:3, 3] = [0.0, 0.085, args.distance_mm / 1000.0]
    q = model.with_palm_transform(q, palm2cam)
    K = np.array([[475.0, 0.0, 319.5], [0.0, 475.0, 239.5], [0.0, 0.0, 1.0]])
    depth = render([(model.vertices(q), model.faces)], K, np.eye(4), size=(480, 640)).depth
    depth = apply_sensor(depth, K, SensorNoise.preset(args.noise), np.random.default_rng(args.seed))
    out = Path(args.out)
    write_depth_png_mm(out, depth)
    prev = preview_path(out)
    write_png(prev, depth_to_color(depth))
    print(f"wrote {out} (depth, mm) and {prev} (preview)")
    return 0

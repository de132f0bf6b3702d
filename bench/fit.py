"""Benchmark of the fitters: the paper's PMF against our LM, on the same frames in one run.

For each camera preset a sequence is simulated with the MakeHuman skin (so the fitter cannot
profit from knowing the skin that made the data; our own skin when ../shared/data is absent, and
the output says so), default sensor noise and the typist's varied hand shapes. Both solvers
track both hands through the same frames. Printed per camera and solver: eq. 11 residual against
every pixel, fingertip error, ms per frame (with the preprocessing both share, and the fitting
alone), iterations; then the speed ratios. A PNG like the paper's Figure 9 (residual against
iterations, both solvers from the same start) is written.

    python bench/fit.py [--frames 45] [--seeds 3,4,5] [--out bench/fit_convergence.png] [--skin ours]

`--skin ours` renders our own skin instead, at the typist's varied hand shapes (up to 10 % in
size, 5 % per finger): the issue's condition for the fitter's targets; the MakeHuman hand is the
harder, foreign case.

Several seeds, since one sequence can be much kinder than the next: with the MakeHuman skin
from overhead, seed 3's fingertip error was half of seed 4's.
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

REPO = Path(__file__).resolve().parent.parent
MAKEHUMAN = Path(os.environ.get("VKEYBOARD_SHARED_DATA", REPO.parent / "shared" / "data")) / "makehuman-hand" / "right_hand.npz"
TEXT = "the quick brown fox jumps"


def simulate(camera: str, seed: int, frames: int, skin: str | None):
    from vkeyboard.simulate import VirtualTypist

    typist = VirtualTypist(text=TEXT, seed=seed, camera=camera, wpm=60, noise="default", skin=skin)
    seq = typist.to_sequence()
    n = min(frames, len(seq))
    return seq, n


def run_solver(seq, n: int, solver: str) -> dict:
    from vkeyboard.fitrun import fit_sequence

    return fit_sequence(seq, solver, max_frames=n)


def convergence_curves(seq, frame: int):
    """Residual (mm) against iterations for both solvers from the same start on one frame."""
    from handfit.fitdata import Background, HandData, Silhouette
    from handfit.lm import LMSolver
    from handfit.model import HandModel
    from handfit.pmf import PMFSolver
    from handfit.preprocess import Preprocessor

    K = np.asarray(seq.K, float)
    bg = seq.background_m()
    obs = Preprocessor().process(seq.depth_m(frame), K, bg)
    hand = obs.hand("right")
    sil = Silhouette.from_mask(obs.depth_filtered > 0)
    data = HandData.from_depth(hand.points, hand.pixels, obs.depth_filtered, K, sil, Background(bg, 0.012))
    model = HandModel.load("right")
    rng = np.random.default_rng(0)
    q0 = seq.gt_pose[frame, 1].copy()
    q0[:3] += [0.006, -0.005, 0.004]
    q0[6:] += rng.normal(0.0, 0.1, 24)
    q0 = model.clamp(q0)
    lm = LMSolver(model).solve(data, q0, K, np.random.default_rng(1), iterations=12)
    pmf = PMFSolver(model).solve(data, q0, K, np.random.default_rng(1), record_history=True)
    lm_curve = [(i, 1000 * r) for i, r in enumerate(lm.history)]
    # PMF's history: at the start of each outer loop and every 10 iterations, then the end.
    pmf_curve = [(min(10 * i, pmf.iterations), 1000 * r) for i, r in enumerate(pmf.history)]
    return lm_curve, pmf_curve


def plot(curves: dict, path: Path) -> None:
    """A small line plot with OpenCV (no plotting library needed)."""
    import cv2

    W, H, m = 720, 420, 60
    img = np.full((H, W, 3), 255, np.uint8)
    xmax = max(x for c in curves.values() for x, _ in c) or 1
    ymax = max(y for c in curves.values() for _, y in c) * 1.1
    px = lambda x: int(m + (W - 2 * m) * x / xmax)
    py = lambda y: int(H - m - (H - 2 * m) * y / ymax)
    cv2.line(img, (m, H - m), (W - m, H - m), (0, 0, 0), 1)
    cv2.line(img, (m, H - m), (m, m), (0, 0, 0), 1)
    for k in range(0, int(ymax) + 1):
        cv2.putText(img, f"{k}", (m - 25, py(k) + 4), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1)
    for x in np.linspace(0, xmax, 7):
        cv2.putText(img, f"{int(x)}", (px(x) - 10, H - m + 18), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 1)
    cv2.putText(img, "iterations", (W // 2 - 40, H - 15), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1)
    cv2.putText(img, "eq. 11 fitting error (mm)", (10, 30), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1)
    colors = {"lm": (200, 60, 0), "pmf": (0, 0, 220)}
    for k, (name, c) in enumerate(curves.items()):
        pts = np.array([(px(x), py(y)) for x, y in c], np.int32)
        cv2.polylines(img, [pts], False, colors[name], 2)
        cv2.putText(img, name, (W - m - 60, m + 20 * k), cv2.FONT_HERSHEY_SIMPLEX, 0.5, colors[name], 2)
    cv2.imwrite(str(path), img)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=45)
    ap.add_argument("--seeds", default="3,4,5",
                    help="typist seeds, comma-separated (each a hand shape, camera placement and motion)")
    ap.add_argument("--out", default=str(REPO / "bench" / "fit_convergence.png"))
    ap.add_argument("--skin", choices=("makehuman", "ours"), default="makehuman",
                    help="the skin the data is rendered with: the MakeHuman hand (the default: not "
                         "the fitter's), or our own skin at the typist's varied hand shapes")
    args = ap.parse_args()
    try:
        seeds = [int(x) for x in args.seeds.split(",") if x.strip()]
    except ValueError:
        ap.error(f"--seeds must be integers separated by commas, got {args.seeds!r}")
    if not seeds:
        ap.error("--seeds names no seed")
    skin = str(MAKEHUMAN) if MAKEHUMAN.exists() and args.skin == "makehuman" else None
    print(f"skin of the data: {'MakeHuman (not the fitter’s)' if skin else 'our own, at the typist’s hand shapes'}"
          f"{' (MakeHuman data absent)' if args.skin == 'makehuman' and not skin else ''}")
    keys = ("residual_mm_mean", "fingertip_err_mm_mean", "fingertip_err_mm_p95", "ms_per_frame_median",
            "fit_ms_per_frame_median")
    ratios = []
    for camera in ("top", "front"):
        per_seed = {"lm": [], "pmf": []}
        for seed in seeds:
            seq, n = simulate(camera, seed, args.frames, skin)
            res = {}
            for solver in ("lm", "pmf"):
                t = time.perf_counter()
                res[solver] = r = run_solver(seq, n, solver)
                per_seed[solver].append([float(r[k]) for k in keys])
                print(f"{camera:5s} seed {seed} {solver:3s}: residual {r['residual_mm_mean']:.2f} mm, fingertip error "
                      f"{r['fingertip_err_mm_mean']} mm mean / {r['fingertip_err_mm_p95']} p95, "
                      f"{r['ms_per_frame_median']:.1f} ms/frame ({r['fit_ms_per_frame_median']:.1f} fitting), "
                      f"{r['iterations_mean']:.1f} iterations/hand, "
                      f"lost {r['lost_frames']}, scale {r['hand_scale']}, width {r['hand_width']} "
                      f"({time.perf_counter() - t:.0f} s)")
            if camera == "top" and seed == seeds[0]:
                lm_curve, pmf_curve = convergence_curves(seq, frame=n // 2)
                plot({"lm": lm_curve, "pmf": pmf_curve}, Path(args.out))
                print(f"convergence (seed {seed}, frame {n // 2}): lm {lm_curve[-1][1]:.2f} mm after "
                      f"{lm_curve[-1][0]} iterations, pmf {pmf_curve[-1][1]:.2f} mm after {pmf_curve[-1][0]}; "
                      f"plot: {args.out}")
        # Each seed's solvers ran on the same frames one after the other: the ratio of the means.
        mean = {solver: np.mean(rows, axis=0) for solver, rows in per_seed.items()}
        # Per frame: the preprocessing included (as `vkeyboard fit` reports it), and the fitting
        # alone (the tracker's update: what the solvers differ in; the preprocessing is shared).
        ratio = mean["pmf"][3] / mean["lm"][3]
        fit_ratio = mean["pmf"][4] / mean["lm"][4]
        ratios.append((ratio, fit_ratio))
        for solver in ("lm", "pmf"):
            m = mean[solver]
            print(f"{camera:5s} {solver:3s} mean over seeds {args.seeds}: residual {m[0]:.2f} mm, fingertip error "
                  f"{m[1]:.1f} mm mean / {m[2]:.1f} p95, {m[3]:.1f} ms/frame ({m[4]:.1f} fitting)")
        print(f"{camera:5s} lm is {ratio:.1f}x faster per frame than pmf ({fit_ratio:.1f}x in the fitting alone); "
              f"residual lm {mean['lm'][0]:.2f} vs pmf {mean['pmf'][0]:.2f} mm")
    print(f"speed ratio pmf/lm per frame: {', '.join(f'{r:.1f}' for r, _ in ratios)}; "
          f"fitting alone: {', '.join(f'{f:.1f}' for _, f in ratios)}")


if __name__ == "__main__":
    sys.exit(main())

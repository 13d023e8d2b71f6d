"""Point-to-plane ICP against small_gicp on the clouds of shared/icp/tests/data (issue 18).

Run through scripts/icp_compare.sh, which makes the virtual environment, builds our
`icp_match` example in release and pins every library to one thread. For each round and each
target (the source's own samples moved, and fresh samples of the same surfaces moved: 15° and
17.5 mm off, 2000 points each; the README there says how they were made) the sides run one
after the other (A B A B), on the same files, from the identity:

* small_gicp: PointCloud + KdTree of the target, estimate_normals(target, 20 neighbours), then
  align(target, source, tree, registration_type="PLANE_ICP", max_correspondence_distance =
  0.05, max_iterations = 100, rotation_epsilon = translation_epsilon = 1e-6, num_threads = 1);
  the time is the best of 5 align calls (the preprocessing is not timed); once more with
  small_gicp's own default tolerances (0.1° and 1 mm per step), which stop earlier and less
  accurately (the setting of the issue's first measurement);
* ours: the `icp_match` example: the same target preprocessing (normals from 20 neighbours,
  KD-tree; not timed), point-to-plane, the same distance, iteration cap and tolerances; the
  best of 5 icp calls, with coarse_stride 1 (every point in every iteration, as small_gicp)
  and 4 (our default coarse-to-fine).

Accuracy: the rotation error (degrees) and the translation error at the source centroid (mm)
of the result against the true motion. Prints a Markdown table (ranges over rounds).
"""

import argparse
import subprocess
import sys
import time

import numpy as np

from compare_common import span


def rot_angle_deg(r):
    c = (np.trace(r) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def errors(t_est, truth, centroid):
    dr = rot_angle_deg(t_est[:3, :3] @ truth[:3, :3].T)
    c = np.append(centroid, 1.0)
    dt = float(np.linalg.norm((t_est @ c)[:3] - (truth @ c)[:3]) * 1e3)
    return dr, dt


def small_gicp_side(source, target, truth, eps=1e-6):
    import small_gicp

    tgt = small_gicp.PointCloud(target)
    tree = small_gicp.KdTree(tgt)
    small_gicp.estimate_normals(tgt, tree, num_neighbors=20, num_threads=1)
    src = small_gicp.PointCloud(source)
    best, res = float("inf"), None
    for _ in range(5):
        t0 = time.perf_counter()
        res = small_gicp.align(
            tgt, src, tree, np.eye(4), registration_type="PLANE_ICP", max_correspondence_distance=0.05,
            num_threads=1, max_iterations=100,
            **({} if eps is None else {"rotation_epsilon": eps, "translation_epsilon": eps}),
        )
        best = min(best, time.perf_counter() - t0)
    dr, dt = errors(np.asarray(res.T_target_source), truth, source.mean(axis=0))
    return {"s": best, "rot": dr, "trans": dt, "iters": int(res.iterations), "converged": bool(res.converged)}


def ours_side(binary, src_path, tgt_path, truth_path, stride):
    out = subprocess.run([binary, src_path, tgt_path, truth_path, str(stride)], check=True, capture_output=True, text=True).stdout
    kv = dict(line.split(" = ") for line in out.splitlines() if " = " in line)
    return {
        "s": float(kv["seconds"]), "rot": float(kv["rot_err_deg"]), "trans": float(kv["trans_err_mm"]),
        "iters": int(kv["iterations"]), "converged": kv["converged"] == "true",
    }


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--ours", required=True, help="path of the release icp_match example")
    ap.add_argument("--data", required=True, help="directory with source_2000.csv, target_*_2000.csv, truth.csv")
    ap.add_argument("--rounds", type=int, default=3)
    args = ap.parse_args()
    import small_gicp  # noqa: F401  (fail early)
    from importlib.metadata import version

    src_path, truth_path = f"{args.data}/source_2000.csv", f"{args.data}/truth.csv"
    source = np.loadtxt(src_path, delimiter=",", skiprows=1)
    truth = np.loadtxt(truth_path, delimiter=",", skiprows=1).reshape(4, 4)
    targets = ["same", "resampled"]
    res = {t: {"sg": [], "sgd": [], "o1": [], "o4": []} for t in targets}
    for r in range(args.rounds):
        for t in targets:
            tgt_path = f"{args.data}/target_{t}_2000.csv"
            target = np.loadtxt(tgt_path, delimiter=",", skiprows=1)
            sg = small_gicp_side(source, target, truth)
            print(f"# round {r + 1} {t} small_gicp: {sg}", file=sys.stderr, flush=True)
            sgd = small_gicp_side(source, target, truth, eps=None)
            print(f"# round {r + 1} {t} small_gicp default tolerances: {sgd}", file=sys.stderr, flush=True)
            res[t]["sgd"].append(sgd)
            o1 = ours_side(args.ours, src_path, tgt_path, truth_path, 1)
            print(f"# round {r + 1} {t} ours stride 1: {o1}", file=sys.stderr, flush=True)
            o4 = ours_side(args.ours, src_path, tgt_path, truth_path, 4)
            print(f"# round {r + 1} {t} ours stride 4: {o4}", file=sys.stderr, flush=True)
            res[t]["sg"].append(sg)
            res[t]["o1"].append(o1)
            res[t]["o4"].append(o4)
    print(f"small_gicp {version('small_gicp')}; {args.rounds} rounds A B A B; one thread; 2000 points, 15° / 17.5 mm off\n")
    print("| target | side | time | ratio small_gicp/ours | rot err | trans err | iterations |")
    print("|---|---|---|---|---|---|---|")
    for t in targets:
        sg = res[t]["sg"]
        rows = [
            ("small_gicp PLANE_ICP, tolerances 1e-6", sg), ("ours, coarse_stride 1", res[t]["o1"]),
            ("ours, coarse_stride 4", res[t]["o4"]), ("small_gicp PLANE_ICP, its default tolerances", res[t]["sgd"]),
        ]
        for name, rs in rows:
            ratio = "—" if rs is sg or rs is res[t]["sgd"] else span([a["s"] / b["s"] for a, b in zip(sg, rs)], lambda v: f"{v:.2f}×")
            print(
                f"| {t} | {name} | {span([x['s'] * 1e3 for x in rs], lambda v: f'{v:.2f} ms')} | {ratio} "
                f"| {span([x['rot'] for x in rs], lambda v: f'{v:.2g}°')} "
                f"| {span([x['trans'] for x in rs], lambda v: f'{v:.2g} mm')} "
                f"| {span([x['iters'] for x in rs], lambda v: str(v))} |"
            )


if __name__ == "__main__":
    main()

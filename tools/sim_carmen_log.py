"""Development tool: a simulated CARMEN log (FLASER or ROBOTLASER1, SICK-like) with ground-truth
relations and poses, in an office building the project never saw: a corridor ring with offices
off both sides, and people walking two lanes of the south corridor (docs/SLAM.md, *Measured*).

    python tools/sim_carmen_log.py SEED OUT_PREFIX [W H ROBOTLASER PEOPLE LAPS]

Writes OUT_PREFIX.clf (the log), .relations (consecutive scans and 300 revisits, t1 t2 x y z
roll pitch yaw) and .gt (stamp x y theta, true poses)."""
import math
import sys

import numpy as np
from s2l_slam.sim.world import World
from s2l_slam.sim.robot import Robot, RobotConfig
from s2l_slam.sim.geometry import ray_cast
from s2l_slam.slam.pose import between

def building(rng, W, H, laps=2, c=2.4, depth=4.0):
    segs = []
    def wall_with_doors(p, q, doors):
        # wall p->q with door gaps (centre fraction, width 0.9)
        p, q = np.array(p, float), np.array(q, float)
        L = np.linalg.norm(q - p)
        d = (q - p) / L
        cuts = sorted(doors)
        a = 0.0
        for f in cuts:
            s = f * L - 0.45
            if s > a + 0.1: segs.append([*(p + a * d), *(p + s * d)])
            a = s + 0.9
        if a < L: segs.append([*(p + a * d), *q])
    def side(p, q, outward):
        # corridor wall p->q, rooms of random width behind it (outward normal), doors into each
        p, q = np.array(p, float), np.array(q, float)
        L = np.linalg.norm(q - p)
        d = (q - p) / L
        n = np.array(outward, float)
        x, doors = 0.0, []
        edges = [0.0]
        while x < L - 3:
            x += rng.uniform(3.0, 6.0)
            x = min(x, L)
            edges.append(x)
        edges[-1] = L
        for a, b in zip(edges[:-1], edges[1:]):
            if rng.random() < 0.75: doors.append((a + rng.uniform(0.8, max(0.9, b - a - 0.8))) / L)
        wall_with_doors(p, q, doors)
        dep = depth * rng.uniform(0.7, 1.0)
        segs.append([*(p + dep * n), *(q + dep * n)])
        for e in edges:
            segs.append([*(p + e * d), *(p + e * d + dep * n)])
    side((0, 0), (W, 0), (0, -1))
    side((W, 0), (W, H), (1, 0))
    side((W, H), (0, H), (0, 1))
    side((0, H), (0, 0), (-1, 0))
    side((c, c), (W - c, c), (0, 1))
    side((W - c, c), (W - c, H - c), (-1, 0))
    side((W - c, H - c), (c, H - c), (0, -1))
    side((c, H - c), (c, c), (1, 0))
    # a few boxes along the corridor
    for _ in range(int(2 * (W + H) / 8)):
        k = rng.integers(4)
        t = rng.uniform(0.1, 0.9)
        x, y = [(t * W, 0.15), (W - 0.15, t * H), (t * W, H - 0.15), (0.15, t * H)][k]
        s = 0.3
        segs += [[x - s, y - s, x + s, y - s], [x + s, y - s, x + s, y + s], [x + s, y + s, x - s, y + s], [x - s, y + s, x - s, y - s]]
    h = c / 2
    wp = np.array([[W - h, h], [W - h, H - h], [h, H - h], [h, h]])
    return World("simlog", np.array(segs), (h + 1.0, h, 0.0), wp, laps=int(laps))

def legs(x, y, r=0.06):
    out = []
    for cy in (y - 0.13, y + 0.13):
        out += [[x - r, cy - r, x + r, cy - r], [x + r, cy - r, x + r, cy + r], [x + r, cy + r, x - r, cy + r], [x - r, cy + r, x - r, cy - r]]
    return out

def main(seed, out, W=40.0, H=24.0, robotlaser=0, people=0, laps=2):
    rng = np.random.default_rng(seed)
    world = building(rng, W, H, laps)
    cfg = RobotConfig(distance_scale_error=0.02, heading_bias=0.01, heading_noise=0.01, turn_noise=0.03)
    robot = Robot(world, cfg, rng)
    n = 361 if robotlaser else 180
    angles = -math.pi / 2 + math.pi / (n - 1 if n % 2 else n) * np.arange(n)
    mount = np.array([0.25, 0.05, 0.03]) if robotlaser else np.zeros(3)
    rmax = 30.0 if robotlaser else 80.0
    walkers = [[rng.uniform(0, W), rng.choice([0.45, 1.95]) + rng.uniform(-0.1, 0.1), rng.uniform(-1, 1)] for _ in range(int(people))]
    dt, t, stamps, gt, lines = 1 / cfg.control_rate_hz, 1000.0, [], [], []
    step = 0
    while not robot.done:
        robot.step(dt)
        t += dt
        step += 1
        if step % 10: continue
        segs = world.segments
        if walkers:
            for w in walkers:
                w[0] = (w[0] + w[2] * 0.2) % W
            segs = np.vstack([segs] + [legs(w[0], w[1]) for w in walkers if np.hypot(w[0] - robot.pose[0], w[1] - robot.pose[1]) > 0.7])
        c, s_ = math.cos(robot.pose[2]), math.sin(robot.pose[2])
        lp = robot.pose + np.array([c * mount[0] - s_ * mount[1], s_ * mount[0] + c * mount[1], mount[2]])
        r, _ = ray_cast(segs, lp[:2], lp[2] + angles, rmax)
        r = np.where(np.isfinite(r), np.round(r + rng.normal(0, 0.01, r.shape), 2), 81.83 if not robotlaser else rmax)
        o = robot.odometry.pose
        oc, os_ = math.cos(o[2]), math.sin(o[2])
        ol = o + np.array([oc * mount[0] - os_ * mount[1], os_ * mount[0] + oc * mount[1], mount[2]])
        if robotlaser:
            lines.append(f"ROBOTLASER1 0 {angles[0]:.6f} {math.pi:.6f} {angles[1]-angles[0]:.6f} {rmax} 0.01 0 {n} " + " ".join(f"{v:.2f}" for v in r) +
                         f" 0 {ol[0]:.6f} {ol[1]:.6f} {ol[2]:.6f} {o[0]:.6f} {o[1]:.6f} {o[2]:.6f} 0 0 0 0 0 {t:.6f} sim {t:.6f}")
        else:
            lines.append(f"FLASER {n} " + " ".join(f"{v:.2f}" for v in r) +
                     f" {ol[0]:.6f} {ol[1]:.6f} {ol[2]:.6f} {o[0]:.6f} {o[1]:.6f} {o[2]:.6f} {t:.6f} sim {t:.6f}")
        stamps.append(t)
        gt.append(robot.pose.copy())
    open(f"{out}.clf", "w").write("\n".join(lines) + "\n")
    gt = np.array(gt)
    stamps = np.array(stamps)
    np.savetxt(f"{out}.gt", np.column_stack([stamps, gt]))
    rel = [(i, i + 1) for i in range(len(gt) - 1)]
    d = np.hypot(*(gt[:, None, :2] - gt[None, :, :2]).transpose(2, 0, 1))
    far = np.abs(stamps[:, None] - stamps[None, :]) > 30
    ii, jj = np.nonzero((d < 2.0) & far & (np.arange(len(gt))[:, None] < np.arange(len(gt))[None, :]))
    pick = rng.choice(len(ii), size=min(300, len(ii)), replace=False)
    rel += [(ii[k], jj[k]) for k in pick]
    with open(f"{out}.relations", "w") as f:
        for i, j in rel:
            x, y, th = between(gt[i], gt[j])
            f.write(f"{stamps[i]:.6f} {stamps[j]:.6f} {x:.6f} {y:.6f} 0 0 0 {th:.6f}\n")
    print(out, len(stamps), "scans", len(rel), "relations", "odom drift end", np.hypot(*(robot.odometry.pose[:2])) )

if __name__ == "__main__":
    main(int(sys.argv[1]), sys.argv[2], *map(float, sys.argv[3:]))

"""Writers: map_server PGM + YAML, a PNG picture of the grid, TUM trajectories."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import yaml

from s2l_slam.slam.grid import FREE_THRESHOLD, OCCUPIED_THRESHOLD, OccupancyGrid

PGM_OCCUPIED, PGM_FREE, PGM_UNKNOWN = 0, 254, 205
PNG_CROP_MARGIN = 1.0  # metres of map kept around the obstacles


def write_map_server(grid: OccupancyGrid, stem: str | Path) -> tuple[Path, Path]:
    """stem.pgm and stem.yaml as map_server / nav2 map_saver write them (trinary)."""
    stem = Path(stem)
    stem.parent.mkdir(parents=True, exist_ok=True)
    p = grid.probabilities()
    image = np.full(p.shape, PGM_UNKNOWN, dtype=np.uint8)
    image[grid.observed & (p >= OCCUPIED_THRESHOLD)] = PGM_OCCUPIED
    image[grid.observed & (p <= FREE_THRESHOLD)] = PGM_FREE
    pgm, meta = stem.with_suffix(".pgm"), stem.with_suffix(".yaml")
    rows, cols = image.shape
    with pgm.open("wb") as f:
        f.write(f"P5\n# resolution {grid.resolution} m/cell\n{cols} {rows}\n255\n".encode())
        f.write(image[::-1].tobytes())  # PGM rows run top (max y) to bottom
    meta.write_text(yaml.safe_dump({
        "image": pgm.name,
        "mode": "trinary",
        "resolution": float(grid.resolution),
        "origin": [round(float(grid.origin[0]), 9), round(float(grid.origin[1]), 9), 0.0],  # not -7.050000000000001
        "negate": 0,
        "occupied_thresh": OCCUPIED_THRESHOLD,
        "free_thresh": FREE_THRESHOLD,
    }, sort_keys=False))
    return pgm, meta


def write_map_png(grid: OccupancyGrid, path: str | Path, crop: bool = True) -> Path:
    """A picture of the grid: black occupied, white free, grey unknown; cropped to the obstacles
    (long beams through windows and doors clear far beyond them)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    shade = np.where(grid.observed, 1.0 - grid.probabilities(), 0.8)
    occupied = grid.observed & (grid.probabilities() >= OCCUPIED_THRESHOLD)
    if crop and occupied.any():
        margin = int(round(PNG_CROP_MARGIN / grid.resolution))
        rows, cols = np.flatnonzero(occupied.any(1)), np.flatnonzero(occupied.any(0))
        shade = shade[max(rows[0] - margin, 0) : rows[-1] + 1 + margin, max(cols[0] - margin, 0) : cols[-1] + 1 + margin]
    plt.imsave(path, shade[::-1], cmap="gray", vmin=0.0, vmax=1.0)
    return path


def write_tum(path: str | Path, stamps, poses) -> Path:
    """TUM trajectory: `stamp x y z qx qy qz qw` per line, planar poses (z = 0, yaw only)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 3)
    half = poses[:, 2] / 2
    zeros = np.zeros(len(poses))
    table = np.column_stack([stamps, poses[:, 0], poses[:, 1], zeros, zeros, zeros, np.sin(half), np.cos(half)])
    np.savetxt(path, table, fmt=["%.6f"] + ["%.6f"] * 7)
    return path


TUM_FIELDS = "stamp x y z qx qy qz qw"


def read_table(path: str | Path, fields: str) -> np.ndarray:
    """(N, len(fields)) numbers of a whitespace-separated text file with one row of `fields` per
    line ('#' lines and blank ones skipped); a malformed line is a ValueError that names the
    file and the line."""
    width, rows = len(fields.split()), []
    for number, line in enumerate(Path(path).read_text(errors="replace").splitlines(), start=1):
        words = line.split()
        if not words or words[0].startswith("#"):
            continue
        try:
            values = [float(w) for w in words]
        except ValueError:
            values = []
        if len(values) != width or not np.isfinite(values).all():
            raise ValueError(f"{path}:{number}: not {width} finite numbers ({fields}): {line[:80]!r}")
        rows.append(values)
    if not rows:
        raise ValueError(f"{path}: no rows (one '{fields}' per line)")
    return np.array(rows)


def read_tum(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """(stamps, (N, 3) poses) of a planar TUM trajectory (read_table's errors)."""
    table = read_table(path, TUM_FIELDS)
    yaw = 2 * np.arctan2(table[:, 6], table[:, 7])
    return table[:, 0], np.column_stack([table[:, 1], table[:, 2], (yaw + np.pi) % (2 * np.pi) - np.pi])

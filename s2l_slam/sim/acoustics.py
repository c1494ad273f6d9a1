"""Geometric acoustics of an in-air sonar in a 2-D world: which echoes come back, from where,
how late and how strong at each frequency.

Scatterers come from the wall segments:
- wall patches: every wall is cut into short patches, each a point scatterer with a narrow
  specular lobe around the wall normal (narrower at high frequency), so a flat wall returns
  energy only near normal incidence;
- vertices: segment endpoints with a wide lobe around the bisector of the free-space wedge the
  sound comes from; a concave corner (wedge under 180 deg) is a retro-reflector and returns
  strongly, a convex edge or a free wall end diffracts weakly; a straight joint is no scatterer.
Paths: first order (emitter -> scatterer -> microphones) and, with multipath on, second order
with one specular bounce on a wall (a mirror, image method) before or after the scatterer.
Every leg must be unoccluded. Gains: spherical spreading 1 / (L1 L2), atmospheric absorption
alpha(f), emitter and microphone directivity (baffled pistons), scatterer lobe, reflectivity.
Smoke is ignored: it does not noticeably affect ultrasound.

Everything per pose is computed in the sonar frame: x forward, y left, z up; the world plane is
z = 0 and the array lies in the y-z plane at x = 0.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.special import j1

# A straight joint within this of 180 deg is part of a smooth wall, not a corner.
_FLAT_JOINT = np.radians(5.0)
# Endpoints closer than this (m) are the same vertex.
_VERTEX_MERGE = 1e-4
# A leg ending on a surface touches it; crossings within this (m) of a leg's ends do not block.
_TOUCH = 1e-3
_FWHM_TO_SIGMA = 1.0 / (2.0 * np.sqrt(2.0 * np.log(2.0)))


@dataclass(frozen=True)
class ScatterModel:
    """The acoustic properties of the world and the sensor that shape echo gains."""

    speed_of_sound: float
    emitter_position: tuple[float, float, float]  # m, sonar frame
    emitter_radius: float  # m, baffled piston
    microphone_radius: float  # m, baffled piston
    frequency_low: float  # Hz, band edges (the lobe widths below are given at these)
    frequency_high: float
    specular_lobe_fwhm_low: float  # rad, wall patch lobe at frequency_low
    specular_lobe_fwhm_high: float  # rad, ... at frequency_high
    vertex_lobe_fwhm: float  # rad
    wall_reflectivity: float  # amplitude per metre of wall patch
    corner_reflectivity: float
    edge_reflectivity: float
    mirror_reflectivity: float
    absorption_slope: float  # dB/m per kHz
    absorption_offset: float  # dB/m
    patch_length: float  # m
    multipath: bool
    min_lobe_gain: float  # echoes whose scatterer lobe is below this (amplitude) are dropped
    max_path_length: float  # m, round trip; longer echoes fall outside the recording


@dataclass(frozen=True)
class Scene:
    """Per-world precomputation: the scatterers of a set of wall segments (world frame)."""

    segments: np.ndarray  # (N, 4)
    patch_centres: np.ndarray  # (P, 2)
    patch_normals: np.ndarray  # (P, 2) unit
    patch_lengths: np.ndarray  # (P,) m
    vertices: np.ndarray  # (V, 2)
    vertex_directions: np.ndarray  # (V, D) sorted angles of the segments leaving each vertex, +inf padded
    vertex_degree: np.ndarray  # (V,)


def build_scene(segments: np.ndarray, patch_length: float) -> Scene:
    seg = np.asarray(segments, dtype=np.float64).reshape(-1, 4)
    a, b = seg[:, :2], seg[:, 2:]
    length = np.hypot(*(b - a).T)
    seg, a, b, length = seg[length > 0], a[length > 0], b[length > 0], length[length > 0]
    tangent = (b - a) / length[:, None]
    count = np.maximum(1, np.round(length / patch_length)).astype(np.int64)
    owner = np.repeat(np.arange(len(seg)), count)
    along = (np.arange(count.sum()) - np.repeat(np.cumsum(count) - count, count) + 0.5) / count[owner]
    centres = a[owner] + along[:, None] * (b - a)[owner]
    normals = np.stack([-tangent[owner, 1], tangent[owner, 0]], axis=1)

    ends = np.concatenate([a, b])
    leaving = np.concatenate([tangent, -tangent])  # direction from each endpoint along its segment
    keys = np.round(ends / _VERTEX_MERGE).astype(np.int64)
    vertices_keys, vertex_of_end = np.unique(keys, axis=0, return_inverse=True)
    vertex_of_end = vertex_of_end.reshape(-1)
    vertices = np.zeros((len(vertices_keys), 2))
    np.add.at(vertices, vertex_of_end, ends)
    degree = np.bincount(vertex_of_end, minlength=len(vertices))
    vertices /= degree[:, None]
    order = np.argsort(vertex_of_end, kind="stable")
    slot = np.arange(len(order)) - np.repeat(np.cumsum(degree) - degree, degree)
    directions = np.full((len(vertices), degree.max()), np.inf)
    directions[vertex_of_end[order], slot] = np.arctan2(leaving[order, 1], leaving[order, 0])
    directions.sort(axis=1)
    return Scene(seg, centres, normals, length[owner] / count[owner], vertices, directions, degree)


@dataclass
class Echoes:
    """Echo paths in the sonar frame. Microphone m hears echo i after
    (emit_length[i] + |apparent[i] - mic_m|) / c."""

    apparent: np.ndarray  # (E, 2) where the echo arrives from (a scatterer or its mirror image)
    emit_length: np.ndarray  # (E,) m, emitter (or its mirror image) to the scatterer
    spreading: np.ndarray  # (E,) 1 / (L1 L2), spherical spreading of both legs (image lengths)
    path_length: np.ndarray  # (E,) m, the whole path (for absorption)
    emit_angle: np.ndarray  # (E,) rad, direction the sound leaves the emitter
    arrive_angle: np.ndarray  # (E,) rad, direction it comes back from
    lobe_angle: np.ndarray  # (E,) rad, off the scatterer's lobe axis
    is_patch: np.ndarray  # (E,) bool: a wall patch (specular lobe) or a vertex (wide lobe)
    amplitude: np.ndarray  # (E,) reflectivity, patch length and mirror losses

    def __len__(self) -> int:
        return len(self.emit_length)

    def select(self, keep: np.ndarray) -> Echoes:
        return Echoes(*(getattr(self, f)[keep] for f in Echoes.__dataclass_fields__))

    @staticmethod
    def concatenate(parts: list[Echoes]) -> Echoes:
        return Echoes(*(np.concatenate([getattr(p, f) for p in parts]) for f in Echoes.__dataclass_fields__))


def point_echoes(points: np.ndarray, model: ScatterModel, amplitude: float = 1.0) -> Echoes:
    """Omnidirectional point reflectors at `points` (K, 2), sonar frame (for physics checks)."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    r = np.hypot(*p.T)
    angle = np.arctan2(p[:, 1], p[:, 0])
    k = len(p)
    return Echoes(p, _emit_length(p, model.emitter_position), 1.0 / r**2, 2.0 * r, angle, angle,
                  np.zeros(k), np.zeros(k, dtype=bool), np.full(k, float(amplitude)))


def lobe_fwhm(model: ScatterModel, frequencies: np.ndarray) -> np.ndarray:
    """Specular lobe width (rad) at each frequency: a power law through the two given widths."""
    exponent = np.log(model.specular_lobe_fwhm_high / model.specular_lobe_fwhm_low) / np.log(
        model.frequency_high / model.frequency_low)
    return model.specular_lobe_fwhm_low * (np.asarray(frequencies) / model.frequency_low) ** exponent


def absorption_db_per_m(model: ScatterModel, frequencies: np.ndarray) -> np.ndarray:
    """Atmospheric absorption alpha(f) = slope * f[kHz] + offset, in dB/m, never negative."""
    return np.maximum(0.0, model.absorption_slope * np.asarray(frequencies) * 1e-3 + model.absorption_offset)


def piston_directivity(angle: np.ndarray, frequencies: np.ndarray, radius: float, c: float) -> np.ndarray:
    """Far-field amplitude (E, F) of a baffled circular piston; nothing behind the baffle."""
    theta = np.asarray(angle)[:, None]
    x = 2.0 * np.pi * np.asarray(frequencies)[None, :] / c * radius * np.abs(np.sin(theta))
    x = np.maximum(x, 1e-9)
    return np.where(np.abs(theta) < np.pi / 2, 2.0 * j1(x) / x * (1.0 + np.cos(theta)) / 2.0, 0.0)


def echo_gains(echoes: Echoes, model: ScatterModel, frequencies: np.ndarray) -> np.ndarray:
    """Amplitude gain (E, F) of each echo at each frequency (Hz)."""
    f = np.asarray(frequencies, dtype=np.float64)
    c = model.speed_of_sound
    sigma = np.where(echoes.is_patch[:, None], lobe_fwhm(model, f)[None, :], model.vertex_lobe_fwhm) * _FWHM_TO_SIGMA
    lobe = np.exp(-0.5 * (echoes.lobe_angle[:, None] / sigma) ** 2)
    absorption = 10.0 ** (-absorption_db_per_m(model, f)[None, :] * echoes.path_length[:, None] / 20.0)
    directivity = (piston_directivity(echoes.emit_angle, f, model.emitter_radius, c)
                   * piston_directivity(echoes.arrive_angle, f, model.microphone_radius, c))
    return (echoes.amplitude * echoes.spreading)[:, None] * lobe * absorption * directivity


def trace_echoes(scene: Scene, pose, model: ScatterModel) -> Echoes:
    """All echoes that reach a sonar at `pose` (x, y, theta) in the world of `scene`."""
    x, y, theta = (float(v) for v in pose)
    c, s = np.cos(theta), np.sin(theta)
    to_sonar = np.array([[c, s], [-s, c]])  # world -> sonar frame rotation (transposed)
    origin = np.array([x, y])
    reach = model.max_path_length / 2.0

    seg = scene.segments
    seg_local = np.hstack([(seg[:, :2] - origin) @ to_sonar.T, (seg[:, 2:] - origin) @ to_sonar.T])
    near_walls = seg_local[_point_segment_distance(seg_local) <= reach]

    patches = (scene.patch_centres - origin) @ to_sonar.T
    patch_near = np.hypot(*patches.T) <= reach
    patches = patches[patch_near]
    patch_normals = scene.patch_normals[patch_near] @ to_sonar.T
    patch_amp = model.wall_reflectivity * scene.patch_lengths[patch_near]

    vertex_points, vertex_axis, vertex_amp = _vertex_scatterers(scene, origin, to_sonar, reach, model)

    points = np.concatenate([patches, vertex_points])
    axes = np.concatenate([patch_normals, vertex_axis])
    amplitude = np.concatenate([patch_amp, vertex_amp])
    is_patch = np.concatenate([np.ones(len(patches), bool), np.zeros(len(vertex_points), bool)])
    widest = np.where(is_patch, max(model.specular_lobe_fwhm_low, model.specular_lobe_fwhm_high),
                      model.vertex_lobe_fwhm) * _FWHM_TO_SIGMA
    max_lobe_angle = widest * np.sqrt(-2.0 * np.log(model.min_lobe_gain))

    dist = np.hypot(*points.T)
    to_sensor = -points / dist[:, None]
    first_angle = _lobe_angle(to_sensor, axes, is_patch)
    first = np.flatnonzero(first_angle <= max_lobe_angle)
    first = first[~_blocked(np.zeros_like(points[first]), points[first], near_walls)]
    parts = [_first_order(points[first], dist[first], first_angle[first], is_patch[first], amplitude[first], model)]
    if model.multipath and len(near_walls):
        parts.append(_second_order(points, axes, is_patch, amplitude, max_lobe_angle, near_walls, model))
    return Echoes.concatenate(parts)


def _vertex_scatterers(scene: Scene, origin, to_sonar, reach: float, model: ScatterModel):
    """Corner and edge scatterers near the sonar: positions and lobe axes in the sonar frame."""
    offset = scene.vertices - origin
    near = np.hypot(*offset.T) <= reach
    directions, degree = scene.vertex_directions[near], scene.vertex_degree[near]
    # The wedge between consecutive segment directions that contains the direction to the sonar.
    toward = np.arctan2(-offset[near, 1], -offset[near, 0])
    j = np.count_nonzero(directions <= toward[:, None], axis=1) - 1
    rows = np.arange(len(j))
    last = directions[rows, degree - 1]
    lower = np.where(j >= 0, directions[rows, np.maximum(j, 0)], last - 2.0 * np.pi)
    upper = np.where(j + 1 < degree, directions[rows, np.minimum(j + 1, directions.shape[1] - 1)],
                     directions[rows, 0] + 2.0 * np.pi)
    opening = upper - lower
    concave = opening < np.pi - _FLAT_JOINT
    convex = opening > np.pi + _FLAT_JOINT
    keep = concave | convex
    axis_angle = 0.5 * (lower + upper)[keep]
    axis = np.stack([np.cos(axis_angle), np.sin(axis_angle)], axis=1) @ to_sonar.T
    amp = np.where(concave[keep], model.corner_reflectivity, model.edge_reflectivity)
    return offset[near][keep] @ to_sonar.T, axis, amp


def _lobe_angle(bisector: np.ndarray, axes: np.ndarray, is_patch: np.ndarray) -> np.ndarray:
    """Angle between the bisector of the in/out directions and each scatterer's lobe axis;
    a patch reflects on both faces, so its angle is taken from the nearer normal."""
    cosine = np.einsum("ij,ij->i", bisector, axes) / np.hypot(*bisector.T)
    cosine = np.where(is_patch, np.abs(cosine), cosine)
    return np.arccos(np.clip(cosine, -1.0, 1.0))


def _first_order(points, dist, lobe_angle, is_patch, amplitude, model: ScatterModel) -> Echoes:
    angle = np.arctan2(points[:, 1], points[:, 0])
    emit = _emit_length(points, model.emitter_position)
    return Echoes(points, emit, 1.0 / dist**2, emit + dist, angle, angle, lobe_angle, is_patch, amplitude)


def _second_order(points, axes, is_patch, amplitude, max_lobe_angle, walls, model: ScatterModel) -> Echoes:
    """Paths with one mirror bounce on a wall: sensor -> Q (wall) -> X -> sensor, and the reverse.
    Q is the specular point of the mirror for the sensor's image S' and the scatterer X."""
    p1, e = walls[:, :2], walls[:, 2:] - walls[:, :2]
    length = np.hypot(*e.T)
    tangent = e / length[:, None]
    normal = np.stack([-tangent[:, 1], tangent[:, 0]], axis=1)
    d_sensor = -np.einsum("wj,wj->w", p1, normal)  # signed distance of the sensor (origin)
    d_point = (points @ normal.T) - np.einsum("wj,wj->w", p1, normal)[None, :]  # (X, W)
    same_side = (d_point * d_sensor[None, :] > 0) & (np.abs(d_point) > _TOUCH)
    # |S'X| is at least the normal distance |d_point| + |d_sensor|: a cheap bound on the path.
    short = np.abs(d_point) + np.abs(d_sensor)[None, :] + np.hypot(*points.T)[:, None] <= model.max_path_length
    xi, wi = np.nonzero(same_side & short)
    image = -2.0 * d_sensor[wi, None] * normal[wi]  # S' = S - 2 d n, S at the origin
    x = points[xi]
    t = d_sensor[wi] / (d_sensor[wi] + d_point[xi, wi])
    q = image + t[:, None] * (x - image)
    u = np.einsum("ij,ij->i", q - p1[wi], tangent[wi])
    on_wall = (u > 0.0) & (u < length[wi])
    image_to_x = np.hypot(*(x - image).T)
    x_dist = np.hypot(*x.T)
    ok = on_wall & (image_to_x + x_dist <= model.max_path_length)
    xi, wi, q, x, image_to_x, x_dist = xi[ok], wi[ok], q[ok], x[ok], image_to_x[ok], x_dist[ok]
    toward_q = (q - x) / np.hypot(*(q - x).T)[:, None]
    toward_s = -x / x_dist[:, None]
    angle = _lobe_angle(toward_q + toward_s, axes[xi], is_patch[xi])
    ok = angle <= max_lobe_angle[xi]
    xi, wi, q, x, image_to_x, x_dist, angle = (v[ok] for v in (xi, wi, q, x, image_to_x, x_dist, angle))
    # Every leg must be clear: sensor-X (shared by both directions), sensor-Q and Q-X.
    zeros = np.zeros_like(x)
    clear = ~(_blocked(zeros, x, walls) | _blocked(zeros, q, walls) | _blocked(q, x, walls))
    xi, wi, q, x, image_to_x, x_dist, angle = (v[clear] for v in (xi, wi, q, x, image_to_x, x_dist, angle))

    x_mirrored = x - 2.0 * (np.einsum("ij,ij->i", x - p1[wi], normal[wi]))[:, None] * normal[wi]
    emitter = np.asarray(model.emitter_position, dtype=np.float64)
    emitter_image = emitter[:2] - 2.0 * (np.einsum("j,ij->i", emitter[:2], normal[wi]) + d_sensor[wi])[:, None] * normal[wi]
    emit_via_mirror = np.sqrt(np.sum((x - emitter_image) ** 2, axis=1) + emitter[2] ** 2)
    emit_direct = _emit_length(x, model.emitter_position)
    angle_x, angle_q = np.arctan2(x[:, 1], x[:, 0]), np.arctan2(q[:, 1], q[:, 0])
    spreading = 1.0 / (image_to_x * x_dist)
    total = image_to_x + x_dist
    amp = amplitude[xi] * model.mirror_reflectivity
    patch = is_patch[xi]
    via_mirror_first = Echoes(x, emit_via_mirror, spreading, total, angle_q, angle_x, angle, patch, amp)
    via_mirror_last = Echoes(x_mirrored, emit_direct, spreading, total, angle_x, angle_q, angle, patch, amp)
    return Echoes.concatenate([via_mirror_first, via_mirror_last])


def _emit_length(points: np.ndarray, emitter) -> np.ndarray:
    e = np.asarray(emitter, dtype=np.float64)
    return np.sqrt((points[:, 0] - e[0]) ** 2 + (points[:, 1] - e[1]) ** 2 + e[2] ** 2)


def _point_segment_distance(segments: np.ndarray) -> np.ndarray:
    """Distance from the origin to each segment (N, 4)."""
    a, e = segments[:, :2], segments[:, 2:] - segments[:, :2]
    u = np.clip(-np.einsum("ij,ij->i", a, e) / np.maximum(np.einsum("ij,ij->i", e, e), 1e-18), 0.0, 1.0)
    return np.hypot(*(a + u[:, None] * e).T)


def _blocked(start: np.ndarray, end: np.ndarray, walls: np.ndarray) -> np.ndarray:
    """Whether each leg start[i] -> end[i] (K, 2) crosses any wall (N, 4) away from its ends."""
    if len(start) == 0 or len(walls) == 0:
        return np.zeros(len(start), dtype=bool)
    d = end - start
    leg = np.maximum(np.hypot(*d.T), 1e-12)
    a, e = walls[:, :2], walls[:, 2:] - walls[:, :2]
    blocked = np.zeros(len(start), dtype=bool)
    chunk = max(1, (1 << 18) // len(walls))
    for lo in range(0, len(start), chunk):
        sl = slice(lo, lo + chunk)
        rel = a[None, :, :] - start[sl, None, :]  # (K, N, 2)
        denom = d[sl, None, 0] * e[None, :, 1] - d[sl, None, 1] * e[None, :, 0]
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (rel[..., 0] * e[None, :, 1] - rel[..., 1] * e[None, :, 0]) / denom
            u = (rel[..., 0] * d[sl, None, 1] - rel[..., 1] * d[sl, None, 0]) / denom
        margin = (_TOUCH / leg[sl])[:, None]
        hit = (u >= 0.0) & (u <= 1.0) & (t > margin) & (t < 1.0 - margin)
        blocked[sl] = hit.any(axis=1)
    return blocked

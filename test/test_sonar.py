"""Sonar physics and the fast chain against the full 450 kHz chain."""

import functools
from dataclasses import replace

import numpy as np
import pytest
from scipy.ndimage import maximum_filter

from s2l_slam import conventions
from s2l_slam.sim.acoustics import absorption_db_per_m, echo_gains, point_echoes
from s2l_slam.sim.dataset import random_poses
from s2l_slam.sim.generator import generate_world
from s2l_slam.sim.sonar import Sonar, SonarConfig, microphone_layout
from s2l_slam.sim.sonar_reference import beamformed, microphone_signals, reference_energy
from s2l_slam.sim.sonar_worker import SonarWorker, SonarWorkerError

QUIET = SonarConfig(noise_rms=0.0)


@pytest.fixture(scope="module")
def sonar():
    return Sonar(QUIET)


def wall(centre, normal_deg, length):
    """One wall segment through `centre` whose normal points at normal_deg."""
    a = np.radians(normal_deg)
    along = np.array([-np.sin(a), np.cos(a)]) * length / 2
    c = np.asarray(centre, dtype=float)
    return np.array([[*(c - along), *(c + along)]])


def test_layout_is_32_microphones_in_7p7_by_4_cm_with_minimum_spacing():
    mics = microphone_layout(SonarConfig())
    assert mics.shape == (32, 3) and np.all(mics[:, 0] == 0)
    assert np.ptp(mics[:, 1]) <= 0.077 and np.ptp(mics[:, 2]) <= 0.04 and np.ptp(mics[:, 1]) > 0.06
    d = np.hypot(*(mics[:, None, 1:] - mics[None, :, 1:]).transpose(2, 0, 1))
    assert d[~np.eye(32, dtype=bool)].min() >= 0.004
    assert not np.allclose(mics, microphone_layout(SonarConfig(layout_seed=8)))


def analytic_pattern(sonar, azimuth0, gains_fn):
    """Wideband beam pattern: integral over the band of |matched-filter spectrum|^2 |array factor|^2."""
    f = np.linspace(15e3, 85e3, 1400)
    spectrum = np.abs(sonar._sweep_spectrum(f)) ** 2 * gains_fn(f)
    du = np.sin(sonar.azimuths)[:, None] - np.sin(azimuth0)
    y = sonar.microphones[:, 1]
    af = np.abs(np.exp(-2j * np.pi * f[None, :, None] * y * du[:, :, None] / 343.0).mean(axis=2)) ** 2
    return (af * spectrum**2).sum(axis=1)


def lobe_figures(pattern_db, peak):
    """-3 dB main-lobe width (bins) and the strongest sidelobe outside the first nulls (dB)."""
    above = pattern_db >= pattern_db[peak] - 3.0
    lo, hi = peak, peak
    while lo > 0 and above[lo - 1]:
        lo -= 1
    while hi < len(above) - 1 and above[hi + 1]:
        hi += 1
    left, right = peak, peak
    while left > 0 and pattern_db[left - 1] < pattern_db[left]:
        left -= 1
    while right < len(pattern_db) - 1 and pattern_db[right + 1] < pattern_db[right]:
        right += 1
    side = np.concatenate([pattern_db[:left], pattern_db[right + 1:]])
    return hi - lo + 1, side.max() - pattern_db[peak]


@functools.cache
def beam_patterns(layout_seed):
    """Measured and analytic patterns (dB) of a point reflector at 4 m, 20 deg."""
    s = Sonar(replace(QUIET, layout_seed=layout_seed))
    azimuth0 = np.radians(20.0)
    echoes = point_echoes(4.0 * np.array([[np.cos(azimuth0), np.sin(azimuth0)]]), s.model)
    measured = s.energy(echoes).sum(axis=1)  # all the echo's energy per azimuth
    expected = analytic_pattern(s, azimuth0, lambda f: echo_gains(echoes, s.model, f)[0] ** 2)
    return 10 * np.log10(measured / measured.max()), 10 * np.log10(expected / expected.max())


@pytest.mark.parametrize("layout_seed", [7, 11])
def test_point_reflector_gives_the_analytic_beam_pattern(layout_seed):
    m_db, e_db = beam_patterns(layout_seed)
    peak = int(np.argmax(e_db))
    assert abs(int(np.argmax(m_db)) - peak) <= 1 and abs(peak - 110) <= 1
    (m_width, m_side), (e_width, e_side) = lobe_figures(m_db, peak), lobe_figures(e_db, peak)
    assert abs(m_width - e_width) <= 1 and 3 <= e_width <= 9  # about 5 deg
    assert abs(m_side - e_side) <= 1.5 and -16 < e_side < -4
    assert np.corrcoef(m_db, e_db)[0, 1] > 0.97


def test_another_layout_has_other_sidelobes():
    (a, _), (b, _) = beam_patterns(7), beam_patterns(11)
    far = np.abs(np.arange(181) - 110) > 10
    assert np.abs(a[far] - b[far]).mean() > 2.0


def test_range_resolution_is_about_c_over_2b(sonar):
    bandwidth = abs(QUIET.sweep_start - QUIET.sweep_end)
    resolution = 343.0 / (2 * bandwidth)
    fine = beamformed(sonar, microphone_signals(sonar, point_echoes(np.array([[2.0, 0.0]]), sonar.model)))[90]
    envelope = np.abs(fine) / np.abs(fine).max()
    width = np.count_nonzero(envelope >= 0.5) / QUIET.sample_rate * 343.0 / 2  # -6 dB width, m
    assert 0.8 * resolution < width < 1.6 * resolution

    def dip(separation):
        pts = np.array([[2.0, 0.0], [2.0 + separation, 0.0]])
        env = np.abs(beamformed(sonar, microphone_signals(sonar, point_echoes(pts, sonar.model)))[90])
        r = np.arange(len(env)) / QUIET.sample_rate * 343.0 / 2
        inside = (r > 2.0) & (r < 2.0 + separation)
        return 20 * np.log10(env[inside].min() / env[(r > 1.99) & (r < 2.01 + separation)].max())

    assert dip(2.0 * resolution) < -3.0  # two reflectors 2 c/2B apart are resolved
    assert dip(0.5 * resolution) > -1.0  # half that is one blob


def test_wall_at_45_deg_returns_at_least_20_db_less_than_at_normal_incidence(sonar):
    normal = sonar.energyscape(wall((2.005, 0.0), 180.0, 2.0), (0.0, 0.0, 0.0))
    oblique = sonar.energyscape(wall((2.005, 0.0), 135.0, 2.0), (0.0, 0.0, 0.0))
    assert np.unravel_index(normal.argmax(), normal.shape) == (90, 200)  # 2 m straight ahead
    assert normal.max() - oblique.max() >= 20.0


def test_corner_returns_strongly(sonar):
    apex, arm = np.array([2.5, 0.0]), 1.5
    ends = apex + arm * np.array([[-np.sqrt(0.5), np.sqrt(0.5)], [-np.sqrt(0.5), -np.sqrt(0.5)]])
    corner = np.array([[*apex, *ends[0]], [*apex, *ends[1]]])
    normal = sonar.energyscape(wall((2.5, 0.0), 180.0, 2.0), (0.0, 0.0, 0.0)).max()
    oblique = sonar.energyscape(wall((2.5, 0.0), 135.0, 2.0), (0.0, 0.0, 0.0)).max()
    for view_deg in (0.0, 30.0):  # on the bisector and well off it
        v = np.radians(view_deg)
        pose = (*(apex - 2.5 * np.array([np.cos(v), np.sin(v)])), v)
        scape = sonar.energyscape(corner, pose)
        assert scape.max() >= normal - 3.0 and scape.max() >= oblique + 25.0
        assert abs(int(np.argmax(scape.max(axis=0))) - 249) <= 1  # at the apex's range


def test_absorption_lowers_far_echoes_by_the_formula():
    on, off = Sonar(QUIET), Sonar(replace(QUIET, absorption_slope=0.0, absorption_offset=0.0))
    f = np.linspace(15e3, 85e3, 2000)
    weight = np.abs(on._sweep_spectrum(f)) ** 4
    for r in (1.0, 4.0):
        echoes = point_echoes(np.array([[r, 0.0]]), on.model)
        loss = 10 * np.log10(on.energy(echoes)[90].sum() / off.energy(echoes)[90].sum())  # boresight beam
        expected = 10 * np.log10(np.sum(weight * 10 ** (-absorption_db_per_m(on.model, f) * 2 * r / 10)) / weight.sum())
        assert loss == pytest.approx(expected, abs=0.3)
    assert absorption_db_per_m(on.model, np.array([20e3, 80e3])) == pytest.approx([0.46, 2.74])
    # spherical spreading alone: energy falls as r^-4
    near, far = (off.energy(point_echoes(np.array([[r, 0.0]]), off.model))[90].sum() for r in (1.0, 4.0))
    assert 10 * np.log10(near / far) == pytest.approx(40 * np.log10(4.0), abs=0.3)


def unmatched_peaks(a, b, level):
    """Peaks of `a` along range (local maxima above `level` dB, at least 3 dB above the lowest of
    the three bins on each side) with no local maximum of `b` within one bin (taken with 0.5 dB
    of slack, so that flat tops count)."""
    padded = np.pad(a, ((0, 0), (3, 3)), mode="edge")
    n = a.shape[1]
    left = np.min([padded[:, 3 - k:3 - k + n] for k in (1, 2, 3)], axis=0)
    right = np.min([padded[:, 3 + k:3 + k + n] for k in (1, 2, 3)], axis=0)
    peak = (a == maximum_filter(a, size=(1, 3))) & (a > level) & (a >= np.maximum(left, right) + 3.0)
    b_peak = b >= maximum_filter(b, size=(1, 3)) - 0.5
    return np.count_nonzero(peak & ~maximum_filter(b_peak, size=(1, 3)))


def test_fast_chain_agrees_with_the_full_chain_on_20_random_scenes(sonar):
    rng = np.random.default_rng(20)
    correlations, unmatched = [], 0
    for i in range(20):
        world = generate_world(1000 + i)
        pose = random_poses(world, 1, rng)[0]
        echoes = sonar.echoes(world, pose)
        fast, full = sonar.to_db(sonar.energy(echoes)), sonar.to_db(reference_energy(sonar, echoes))
        correlations.append(np.corrcoef(fast.ravel(), full.ravel())[0, 1])
        level = QUIET.db_floor + 40  # 14 dB over the default noise floor
        unmatched += unmatched_peaks(full, fast, level) + unmatched_peaks(fast, full, level)
    assert min(correlations) >= 0.98 and unmatched == 0


def test_noise_floor_matches_the_full_chain():
    noisy = Sonar(SonarConfig())
    empty = point_echoes(np.zeros((0, 2)), noisy.model)
    fast = noisy.to_db(noisy.energy(empty, np.random.default_rng(1)))
    full = noisy.to_db(reference_energy(noisy, empty, np.random.default_rng(1)))
    assert fast.mean() == pytest.approx(full.mean(), abs=0.5)
    assert fast.std() == pytest.approx(full.std(), abs=0.5)


def test_energyscape_shape_scale_and_determinism(sonar):
    noisy = Sonar(SonarConfig())
    segs = wall((3.0, 0.5), 180.0, 3.0)
    a = noisy.energyscape(segs, (0.0, 0.0, 0.1), np.random.default_rng(3))
    b = noisy.energyscape(segs, (0.0, 0.0, 0.1), np.random.default_rng(3))
    assert a.shape == (conventions.AZIMUTH_COUNT, conventions.ENERGYSCAPE_RANGE_BINS) and a.dtype == np.float32
    np.testing.assert_array_equal(a, b)
    meta = noisy.metadata.axes
    assert meta.energy_scale == conventions.ENERGYSCAPE_SCALE_DB and a.min() >= meta.scale_floor
    assert (meta.azimuth_count, meta.range_count, meta.range_max) == (181, 500, 5.0)
    # the same scene in world coordinates: the sonar frame follows the pose
    shifted = segs + np.array([1.0, 2.0, 1.0, 2.0])
    np.testing.assert_allclose(sonar.energyscape(shifted, (1.0, 2.0, 0.1)), sonar.energyscape(segs, (0.0, 0.0, 0.1)), atol=0.05)


def test_the_sonar_worker_process_gives_the_energyscapes_of_this_process_in_order():
    room = np.array([[3, -2, 3, 2], [3, 2, -1, 2], [-1, 2, -1, -2], [-1, -2, 3, -2]], dtype=float)
    poses = [(0.5, 0.3, 0.2), (0.6, 0.3, 0.25), (1.0, -0.5, -1.0)]
    config = replace(SonarConfig(), microphone_jitter=0.001)  # a config off the defaults travels too
    here, there = (SonarWorker(config, room, [4, 2], separate_process=p) for p in (False, True))
    try:
        for worker in (here, there):
            for pose in poses:
                worker.request(pose)
        for _ in poses:
            np.testing.assert_array_equal(there.receive(), here.receive())  # noise included
        there.request(poses[0])
        there._process.kill()
        with pytest.raises(SonarWorkerError, match="sonar worker process stopped"):
            there.receive()
    finally:
        there.close()


def test_multipath_adds_later_echoes(sonar):
    room = np.array([[3, -2, 3, 2], [3, 2, -1, 2], [-1, 2, -1, -2], [-1, -2, 3, -2]], dtype=float)
    pose = (0.5, 0.3, 0.2)
    single = Sonar(replace(QUIET, multipath=False))
    assert len(sonar.echoes(room, pose)) > len(single.echoes(room, pose))
    late = single.energyscape(room, pose)[:, 400:].max(), sonar.energyscape(room, pose)[:, 400:].max()
    assert late[1] > late[0] + 10.0

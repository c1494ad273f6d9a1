"""The simulated eRTIS-like in-air sonar: 32 microphones and one emitter, a downward FM sweep,
and the measurement chain of the real sensor down to an energyscape (181 azimuths x 500 range
bins, log energy in dB).

The echoes come from acoustics.py (geometry and frequency-dependent gains). This module turns
them into the energyscape along the real chain — microphone signals with noise, matched filter,
delay-and-sum beamforming over the shared azimuth grid, envelope, integrate-and-dump over each
range bin, dB — in a fast, equivalent formulation:

- complex baseband around the band centre, sampled at 8 samples per range bin for synthesis and
  4 for the beamformed output (the band is 60 kHz wide; the bins are 58 us long);
- echoes placed per microphone as fractional-delay impulses (a least-squares polyphase kernel)
  with their exact carrier phase, one FFT per microphone and gain node; the matched-filtered
  spectrum is 2 |S(f)|^2 times the echo gains, interpolated in frequency between five nodes
  (cardinal cubic splines);
- microphone noise added in the same spectra with the statistics of white noise at 450 kHz
  after the matched filter;
- far-field delay-and-sum as phase steering in 1 kHz sub-bands, to second order in frequency
  within each (one matrix product per sub-band);
- one inverse FFT per azimuth, |.|^2 averaged over each range bin.

sonar_reference.py holds the full chain (real signals at 450 kHz, time-domain sweep echoes,
matched filter, Hilbert envelope, exact delays); a test checks that both agree.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.fft
import scipy.sparse
from scipy.interpolate import CubicSpline
from scipy.signal.windows import tukey
from threadpoolctl import ThreadpoolController

from s2l_slam import conventions
from s2l_slam.config import check_signs
from s2l_slam.sim.acoustics import Echoes, ScatterModel, build_scene, echo_gains, trace_echoes

# Fast path numerics (accuracy checked against the full chain by test_sonar).
_OUTPUT_SAMPLES_PER_BIN = 4
_SYNTHESIS_OVERSAMPLING = 2
_KERNEL_TAPS = 8
_KERNEL_PHASES = 64
_SUBBAND_BINS = 32
_STEERING_ORDER = 2  # Taylor terms of the steering phase in f - f_q within a sub-band
_GAIN_NODES = 5
_ECHO_RANGE_MARGIN = 0.06  # m: echoes this far beyond range_max still leak into the last bins


@dataclass(frozen=True)
class SonarConfig:
    """The sonar: array, emitted signal, acoustics of the world, noise and output scale."""

    microphone_count: int = 32
    """Number of microphones."""
    array_width: float = 0.077
    """m, horizontal (y) extent of the pseudo-random microphone layout."""
    array_height: float = 0.04
    """m, vertical (z) extent of the layout."""
    microphone_min_spacing: float = 0.004
    """m, no two microphones closer than this."""
    layout_seed: int = 7
    """Seed of the pseudo-random layout (a different seed is a different array)."""
    microphone_jitter: float = 0.0
    """m, standard deviation of the true microphone positions around the nominal layout that
    the beamformer assumes (0: a perfectly calibrated array)."""
    emitter_position: tuple[float, float, float] = (0.0, 0.0, -0.035)
    """m, the emitter in the sonar frame (x forward, y left, z up), beside (below) the array."""
    emitter_radius: float = 0.003
    """m, radius of the emitter modelled as a baffled piston (sets its directivity)."""
    microphone_radius: float = 0.0005
    """m, radius of a microphone port modelled as a baffled piston."""
    sweep_start: float = 80e3
    """Hz, the downward FM sweep starts here ..."""
    sweep_end: float = 20e3
    """Hz, ... and ends here."""
    sweep_duration: float = 2e-3
    """s, length of the emitted sweep."""
    sweep_taper: float = 0.2
    """Fraction of the sweep inside a Tukey taper (lower range sidelobes)."""
    sample_rate: float = 450e3
    """Hz, microphone sampling rate."""
    speed_of_sound: float = 343.0
    """m/s, assumed by the processing (range axis, beam steering)."""
    speed_of_sound_error: float = 0.0
    """Relative error of the true speed of sound in the air against the assumed one."""
    specular_lobe_fwhm_low_deg: float = 8.0
    """deg, full width at half maximum of a wall patch's specular lobe at the lowest frequency."""
    specular_lobe_fwhm_high_deg: float = 5.0
    """deg, the same at the highest frequency (narrower: the lobe follows a power law between)."""
    vertex_lobe_fwhm_deg: float = 70.0
    """deg, lobe width of edges, corners and wall ends."""
    wall_patch_length: float = 0.025
    """m, walls are cut into patches of about this length."""
    wall_reflectivity: float = 12.0
    """Amplitude reflectivity of walls per metre of patch."""
    corner_reflectivity: float = 1.0
    """Amplitude reflectivity of a concave corner (a retro-reflector)."""
    edge_reflectivity: float = 0.2
    """Amplitude reflectivity of a convex edge or a free wall end (diffraction)."""
    mirror_reflectivity: float = 0.8
    """Amplitude loss of one specular bounce in a second-order path."""
    absorption_slope: float = 0.038
    """dB/m per kHz: atmospheric absorption alpha(f) = slope * f[kHz] + offset."""
    absorption_offset: float = -0.3
    """dB/m, see absorption_slope."""
    multipath: bool = True
    """Include second-order (one mirror bounce) paths."""
    min_lobe_gain: float = 0.003
    """Echoes whose scatterer lobe is weaker than this (amplitude) are left out."""
    min_echo_amplitude: float = 3e-4
    """Echoes weaker than this at every frequency (amplitude relative to a unit point reflector
    at 1 m, about 10 dB under the default noise floor) are left out."""
    noise_rms: float = 0.05
    """RMS microphone noise per sample, relative to the echo amplitude of a unit point
    reflector at 1 m."""
    noise_seed: int = 0
    """Seed of the noise when the caller passes no generator."""
    db_floor: float = -90.0
    """dB, the energyscape is clipped to this floor."""

    def __post_init__(self) -> None:
        check_signs(self, "sonar.", positive=(
            "microphone_count", "array_width", "array_height", "emitter_radius", "microphone_radius", "sweep_start",
            "sweep_end", "sweep_duration", "sample_rate", "speed_of_sound", "wall_patch_length"),
            non_negative=("microphone_min_spacing", "microphone_jitter", "noise_rms", "min_lobe_gain", "min_echo_amplitude"))
        if not -1.0 < self.speed_of_sound_error < 1.0:
            raise ValueError(f"sonar.speed_of_sound_error must lie between -1 and 1, got {self.speed_of_sound_error}")


@dataclass(frozen=True)
class EnergyscapeMetadata:
    """What an energyscape's numbers mean (the fields of the Energyscape message)."""

    axes: conventions.EnergyscapeAxes
    speed_of_sound: float
    frequency_min: float
    frequency_max: float


def microphone_layout(config: SonarConfig) -> np.ndarray:
    """Nominal microphone positions (M, 3) in the sonar frame: pseudo-random in the y-z plane
    with a minimum spacing, centred on the origin."""
    rng = np.random.default_rng(config.layout_seed)
    half = np.array([config.array_width, config.array_height]) / 2.0
    chosen: list[np.ndarray] = []
    for _ in range(100_000):
        if len(chosen) == config.microphone_count:
            break
        p = rng.uniform(-half, half)
        if all(np.hypot(*(p - q)) >= config.microphone_min_spacing for q in chosen):
            chosen.append(p)
    else:
        raise ValueError("sonar: the microphones do not fit the array with that minimum spacing")
    yz = np.asarray(chosen)
    return np.column_stack([np.zeros(len(yz)), yz])


def emitted_sweep(config: SonarConfig) -> np.ndarray:
    """The emitted downward linear FM sweep at the sample rate, Tukey-tapered, unit amplitude."""
    n = int(round(config.sweep_duration * config.sample_rate))
    t = np.arange(n) / config.sample_rate
    rate = (config.sweep_end - config.sweep_start) / config.sweep_duration
    return tukey(n, config.sweep_taper) * np.cos(2.0 * np.pi * (config.sweep_start * t + 0.5 * rate * t**2))


def sonar_metadata(config: SonarConfig) -> EnergyscapeMetadata:
    """What the energyscapes of a sonar with this config mean, without setting the sonar up."""
    azimuths = conventions.azimuths()
    sweep_energy = (1.0 / config.sample_rate) * float(np.sum(emitted_sweep(config) ** 2))
    axes = conventions.EnergyscapeAxes(
        azimuth_min=float(azimuths[0]), azimuth_max=float(azimuths[-1]), azimuth_count=len(azimuths),
        range_min=float(conventions.ENERGYSCAPE_RANGE_MIN), range_max=float(conventions.ENERGYSCAPE_RANGE_MAX),
        range_count=conventions.ENERGYSCAPE_RANGE_BINS, energy_scale=conventions.ENERGYSCAPE_SCALE_DB,
        # the squared peak of the matched filter's analytic output for a unit echo
        scale_reference=sweep_energy**2, scale_floor=config.db_floor)
    return EnergyscapeMetadata(axes, speed_of_sound=config.speed_of_sound,
                               frequency_min=min(config.sweep_start, config.sweep_end),
                               frequency_max=max(config.sweep_start, config.sweep_end))


def scatter_model(config: SonarConfig) -> ScatterModel:
    return ScatterModel(
        speed_of_sound=config.speed_of_sound * (1.0 + config.speed_of_sound_error),
        emitter_position=tuple(config.emitter_position),
        emitter_radius=config.emitter_radius,
        microphone_radius=config.microphone_radius,
        frequency_low=min(config.sweep_start, config.sweep_end),
        frequency_high=max(config.sweep_start, config.sweep_end),
        specular_lobe_fwhm_low=math.radians(config.specular_lobe_fwhm_low_deg),
        specular_lobe_fwhm_high=math.radians(config.specular_lobe_fwhm_high_deg),
        vertex_lobe_fwhm=math.radians(config.vertex_lobe_fwhm_deg),
        wall_reflectivity=config.wall_reflectivity,
        corner_reflectivity=config.corner_reflectivity,
        edge_reflectivity=config.edge_reflectivity,
        mirror_reflectivity=config.mirror_reflectivity,
        absorption_slope=config.absorption_slope,
        absorption_offset=config.absorption_offset,
        patch_length=config.wall_patch_length,
        multipath=config.multipath,
        min_lobe_gain=config.min_lobe_gain,
        max_path_length=2.0 * (conventions.ENERGYSCAPE_RANGE_MAX + _ECHO_RANGE_MARGIN),
    )


# OpenBLAS worker threads busy-wait: on a small shared machine they make the beamforming's many
# small matrix products 5 to 100 times slower than one thread, so those run on one.
_BLAS = ThreadpoolController()



class Sonar:
    """Energyscapes of a world seen from a sonar pose.

    `energyscape(world_or_segments, pose)` returns float32 (181, 500) dB relative to
    `metadata.scale_reference`, clipped to `metadata.scale_floor`; `pose` is the sonar's pose
    (x, y, theta) in the world, facing +x of sonar_link.
    """

    def __init__(self, config: SonarConfig = SonarConfig()):
        self.config = config
        self.model = scatter_model(config)
        self.microphones = microphone_layout(config)  # nominal: what the beamformer assumes
        jitter = np.random.default_rng([config.layout_seed, 1]).normal(0.0, 1.0, self.microphones.shape)
        jitter[:, 0] = 0.0
        self.true_microphones = self.microphones + config.microphone_jitter * jitter
        self.sweep = emitted_sweep(config)
        self.azimuths = conventions.azimuths()
        self.range_edges = np.linspace(conventions.ENERGYSCAPE_RANGE_MIN, conventions.ENERGYSCAPE_RANGE_MAX,
                                       conventions.ENERGYSCAPE_RANGE_BINS + 1)
        self.metadata = sonar_metadata(config)
        self.scale_reference = self.metadata.axes.scale_reference
        self._scene_key: bytes | None = None
        self._scene = None
        self._rng = np.random.default_rng(config.noise_seed)
        self._setup_baseband()

    # --- public -------------------------------------------------------------------------------
    def echoes(self, world_or_segments, pose) -> Echoes:
        segments = np.asarray(getattr(world_or_segments, "segments", world_or_segments), dtype=np.float64)
        key = segments.tobytes()
        if key != self._scene_key:
            self._scene = build_scene(segments, self.config.wall_patch_length)
            self._scene_key = key
        echoes = trace_echoes(self._scene, pose, self.model)
        return echoes.select(echo_gains(echoes, self.model, self.gain_nodes).max(axis=1) >= self.config.min_echo_amplitude)

    def energyscape(self, world_or_segments, pose, rng: np.random.Generator | None = None) -> np.ndarray:
        """dB energyscape (181, 500) float32 of the world (a World or segments (N, 4))."""
        return self.to_db(self.energy(self.echoes(world_or_segments, pose), rng))

    def to_db(self, energy: np.ndarray) -> np.ndarray:
        db = 10.0 * np.log10(np.maximum(energy, 1e-30) / self.scale_reference)
        return np.maximum(db, self.config.db_floor).astype(np.float32)

    def energy(self, echoes: Echoes, rng: np.random.Generator | None = None) -> np.ndarray:
        """Linear energy (181, 500): mean |beamformed analytic signal|^2 over each range bin."""
        spectra = self._microphone_spectra(echoes)
        if self.config.noise_rms > 0:
            spectra += self._noise(rng if rng is not None else self._rng)
        with _BLAS.limit(limits=1, user_api="blas"):
            return self._beamform_energy(spectra)

    # --- fast chain ---------------------------------------------------------------------------
    def _setup_baseband(self) -> None:
        c = self.config
        bins = conventions.ENERGYSCAPE_RANGE_BINS
        bin_width = (self.range_edges[-1] - self.range_edges[0]) / bins
        self.bin_time = 2.0 * bin_width / c.speed_of_sound
        self.t_out = self.bin_time / _OUTPUT_SAMPLES_PER_BIN
        self.t_syn = self.t_out / _SYNTHESIS_OVERSAMPLING
        self.n_out = 1 << math.ceil(math.log2(bins * _OUTPUT_SAMPLES_PER_BIN * 1.02))
        self.n_syn = self.n_out * _SYNTHESIS_OVERSAMPLING
        # Output sample n stands for time t_origin + n * t_out: each bin holds 4 centred samples.
        self.t_origin = self.range_edges[0] * 2.0 / c.speed_of_sound + self.t_out / 2.0
        self.carrier = 0.5 * (c.sweep_start + c.sweep_end)
        # The baseband grid (FFT order) spans carrier +- 34 kHz: the whole sweep band and its skirts.
        k = np.fft.fftfreq(self.n_out, 1.0 / self.n_out).astype(np.int64)
        dnu = 1.0 / (self.n_out * self.t_out)
        self.band_freqs = self.carrier + k * dnu
        power = np.abs(self._sweep_spectrum(self.band_freqs)) ** 2
        self.gain_nodes = np.linspace(self.model.frequency_low, self.model.frequency_high, _GAIN_NODES)
        # Cardinal cubic splines through the nodes (constant beyond the end nodes).
        clamped = np.clip(self.band_freqs, self.gain_nodes[0], self.gain_nodes[-1])
        basis = CubicSpline(self.gain_nodes, np.eye(_GAIN_NODES))(clamped).T
        self._node_filters = (2.0 * power[None, :] * basis).astype(np.complex64)  # (K, F)
        self._syn_index = np.mod(k, self.n_syn)
        # Far-field delay-and-sum: mic m is delayed by y_m sin(a) / c, a phase exp(-2j pi f delay).
        # Per sub-band: the phase at its centre frequency f_q times a Taylor series in f - f_q
        # (a bare sub-band step would alias into ghost echoes).
        subbands = self.band_freqs.reshape(-1, _SUBBAND_BINS)
        centres = subbands.mean(axis=1)
        half_width = 0.5 * _SUBBAND_BINS * dnu
        offsets = (subbands - centres[:, None]) / half_width  # (Q, S), in [-1, 1]
        self._subband_powers = np.stack([offsets**n for n in range(_STEERING_ORDER + 1)], axis=1).astype(np.float32)
        delays = np.outer(np.sin(self.azimuths), self.microphones[:, 1]) / c.speed_of_sound  # (A, M)
        delays[np.abs(delays) < 1e-12] = 0.0  # sin(0) is 6e-17 here: no denormals in the products
        steering = np.exp(-2j * np.pi * centres[:, None, None] * delays[None]) / len(self.microphones)
        step = -2j * np.pi * half_width * delays[None]
        terms = [steering * step**n / math.factorial(n) for n in range(_STEERING_ORDER + 1)]
        self._steering = np.concatenate(terms, axis=2).astype(np.complex64)  # (Q, A, (order + 1) M)
        self._kernel = _fractional_delay_table(
            _KERNEL_TAPS, _KERNEL_PHASES, 2.0 * np.pi * np.abs(k).max() * dnu * self.t_syn)
        # Noise: white at the sample rate, through the matched filter and the analytic signal
        # (power spectral density 4 N0 |S|^2), as complex bin values of the output grid.
        n0 = c.noise_rms**2 / c.sample_rate
        self._noise_std = np.sqrt(4.0 * n0 * power * self.n_out * self.t_out / 2.0).astype(np.float32)

    def _sweep_spectrum(self, freqs: np.ndarray) -> np.ndarray:
        """Continuous Fourier transform of the sampled sweep at `freqs` (Hz)."""
        t = np.arange(len(self.sweep)) / self.config.sample_rate
        return (np.exp(-2j * np.pi * np.outer(freqs, t)) @ self.sweep) / self.config.sample_rate

    def _microphone_spectra(self, echoes: Echoes) -> np.ndarray:
        """Baseband spectra (M, F) of the matched-filtered analytic microphone signals."""
        mic = self.true_microphones
        m_count, taps = len(mic), _KERNEL_TAPS
        if len(echoes) == 0:
            return np.zeros((m_count, len(self.band_freqs)), dtype=np.complex64)
        gains = echo_gains(echoes, self.model, self.gain_nodes).astype(np.float32)  # (E, K)
        arrive = np.sqrt((echoes.apparent[:, None, 0] - mic[None, :, 0]) ** 2
                         + (echoes.apparent[:, None, 1] - mic[None, :, 1]) ** 2 + mic[None, :, 2] ** 2)
        delay = (echoes.emit_length[:, None] + arrive) / self.model.speed_of_sound  # (E, M)
        position = (delay - self.t_origin) / self.t_syn
        base = np.floor(position)
        kernel = self._kernel[np.rint((position - base) * _KERNEL_PHASES).astype(np.intp)]  # (E, M, L)
        first = base.astype(np.int32) - (taps // 2 - 1) + (np.arange(m_count, dtype=np.int32) * self.n_syn)
        rows = (first[..., None] + np.arange(taps, dtype=np.int32)).ravel()
        np.clip(rows, 0, m_count * self.n_syn - 1, out=rows)
        values = (np.exp(-2j * np.pi * self.carrier * delay).astype(np.complex64)[..., None] * kernel).ravel()
        # Impulse trains of every microphone (rows) from every echo (columns), one per gain node.
        placement = scipy.sparse.csc_matrix(
            (values, rows, np.arange(len(echoes) + 1) * (m_count * taps)), shape=(m_count * self.n_syn, len(echoes)))
        trains = np.ascontiguousarray((placement @ gains).T).reshape(-1, m_count, self.n_syn)  # (K, M, N)
        node_spectra = scipy.fft.fft(trains, axis=2, overwrite_x=True)[:, :, self._syn_index]
        spectra = self._node_filters[0] * node_spectra[0]
        for k in range(1, len(node_spectra)):
            spectra += self._node_filters[k] * node_spectra[k]
        return spectra

    def _noise(self, rng: np.random.Generator) -> np.ndarray:
        shape = (len(self.true_microphones), len(self.band_freqs))
        noise = rng.standard_normal(shape, dtype=np.float32) + 1j * rng.standard_normal(shape, dtype=np.float32)
        return noise * self._noise_std

    def _beamform_energy(self, spectra: np.ndarray) -> np.ndarray:
        q, a_count = self._steering.shape[0], len(self.azimuths)
        sub = spectra.reshape(len(spectra), q, _SUBBAND_BINS).transpose(1, 0, 2)  # (Q, M, S)
        sub = (sub[:, None] * self._subband_powers[:, :, None, :]).reshape(q, -1, _SUBBAND_BINS)  # (Q, (order+1) M, S)
        beams = (self._steering @ sub).transpose(1, 0, 2).reshape(a_count, -1)  # (A, F), FFT order
        signal = scipy.fft.ifft(beams, axis=1, overwrite_x=True)
        n = conventions.ENERGYSCAPE_RANGE_BINS * _OUTPUT_SAMPLES_PER_BIN
        power = np.square(signal[:, :n].real) + np.square(signal[:, :n].imag)
        # ifft carries 1 / n_out; the continuous-time signal needs n_out * dnu = 1 / t_out.
        scale = np.float32(1.0 / (self.t_out**2 * _OUTPUT_SAMPLES_PER_BIN))
        return power.reshape(a_count, -1, _OUTPUT_SAMPLES_PER_BIN).sum(axis=2) * scale


def _fractional_delay_table(taps: int, phases: int, band: float) -> np.ndarray:
    """Least-squares fractional-delay kernels (phases + 1, taps): row p delays by p / phases of
    a sample, accurate over |omega| <= band (rad/sample); taps cover -(taps/2 - 1) .. taps/2."""
    offsets = np.arange(taps) - (taps // 2 - 1)
    omega = np.linspace(0.0, band, 256)
    design = np.concatenate([np.cos(np.outer(omega, offsets)), np.sin(np.outer(omega, offsets))])
    mu = np.arange(phases + 1) / phases
    target = np.concatenate([np.cos(np.outer(omega, mu)), np.sin(np.outer(omega, mu))])
    table, *_ = np.linalg.lstsq(design, target, rcond=None)
    return table.T.astype(np.float32)

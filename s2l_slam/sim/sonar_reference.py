"""The full measurement chain of the sonar at the microphones' sample rate, the reference that
the fast path in sonar.py must agree with (a test checks it on random scenes).

Stage by stage, on real signals at 450 kHz: each microphone records the sweep echoes (each echo
the emitted sweep through its frequency-dependent gain, delayed exactly, synthesised as an ideal
band-limited signal) plus white noise; matched filter (correlation with the emitted sweep);
analytic signal (Hilbert transform); delay-and-sum over the 181 azimuths with exact far-field
delays; envelope |.|; energy averaged over each range bin. Slow (about a second per scene) and
plain on purpose.
"""

from __future__ import annotations

import numpy as np
import scipy.fft
from scipy.signal import hilbert

from s2l_slam.sim.acoustics import Echoes, echo_gains
from s2l_slam.sim.sonar import Sonar

_BAND_THRESHOLD = 1e-6  # sweep spectrum bins below this fraction of the peak power are zero
_AZIMUTH_CHUNK = 16


def microphone_signals(sonar: Sonar, echoes: Echoes, rng: np.random.Generator | None = None) -> np.ndarray:
    """Raw microphone signals (M, N) at the sample rate: echoes plus noise."""
    cfg = sonar.config
    dt = 1.0 / cfg.sample_rate
    n = _record_length(sonar)
    freqs = scipy.fft.rfftfreq(n, dt)
    sweep_spectrum = scipy.fft.rfft(sonar.sweep, n) * dt
    band = np.flatnonzero(np.abs(sweep_spectrum) ** 2 >= _BAND_THRESHOLD * np.max(np.abs(sweep_spectrum) ** 2))
    gains = echo_gains(echoes, sonar.model, freqs[band])  # (E, F)
    mic = sonar.true_microphones
    spectra = np.zeros((len(mic), len(freqs)), dtype=np.complex128)
    for m, (mx, my, mz) in enumerate(mic):
        arrive = np.sqrt((echoes.apparent[:, 0] - mx) ** 2 + (echoes.apparent[:, 1] - my) ** 2 + mz**2)
        delay = (echoes.emit_length + arrive) / sonar.model.speed_of_sound
        spectra[m, band] = sweep_spectrum[band] * np.sum(gains * np.exp(-2j * np.pi * np.outer(delay, freqs[band])), axis=0)
    signals = scipy.fft.irfft(spectra, n, axis=1) / dt
    if cfg.noise_rms > 0:
        rng = rng if rng is not None else np.random.default_rng(cfg.noise_seed)
        signals += cfg.noise_rms * rng.standard_normal(signals.shape)
    return signals


def beamformed(sonar: Sonar, signals: np.ndarray) -> np.ndarray:
    """Analytic delay-and-sum output (A, N) of raw signals (M, N) at the sample rate."""
    cfg = sonar.config
    dt = 1.0 / cfg.sample_rate
    n = signals.shape[1]
    matched = scipy.fft.irfft(scipy.fft.rfft(signals, axis=1) * np.conj(scipy.fft.rfft(sonar.sweep, n)), n, axis=1) * dt
    analytic = hilbert(matched, axis=1)
    spectra = scipy.fft.fft(analytic, axis=1)
    freqs = scipy.fft.fftfreq(n, dt)
    band = np.flatnonzero(np.abs(spectra).max(axis=0) > 0)
    band = band[freqs[band] > 0]
    delays = np.outer(np.sin(sonar.azimuths), sonar.microphones[:, 1]) / cfg.speed_of_sound  # (A, M)
    out = np.zeros((len(sonar.azimuths), n), dtype=np.complex128)
    for lo in range(0, len(sonar.azimuths), _AZIMUTH_CHUNK):
        steer = np.exp(-2j * np.pi * delays[lo:lo + _AZIMUTH_CHUNK, :, None] * freqs[band])
        out[lo:lo + _AZIMUTH_CHUNK, band] = np.einsum("amf,mf->af", steer, spectra[:, band]) / len(signals)
    return scipy.fft.ifft(out, axis=1)


def reference_energy(sonar: Sonar, echoes: Echoes, rng: np.random.Generator | None = None) -> np.ndarray:
    """Linear energy (181, 500) along the full chain: mean |beam|^2 over each range bin."""
    beams = beamformed(sonar, microphone_signals(sonar, echoes, rng))
    ranges = np.arange(beams.shape[1]) / sonar.config.sample_rate * sonar.config.speed_of_sound / 2.0
    starts = np.searchsorted(ranges, sonar.range_edges)
    power = np.abs(beams[:, : starts[-1]]) ** 2
    return np.add.reduceat(power, starts[:-1], axis=1) / np.diff(starts)


def _record_length(sonar: Sonar) -> int:
    duration = sonar.model.max_path_length / sonar.model.speed_of_sound + sonar.config.sweep_duration
    return int(2 ** np.ceil(np.log2(1.1 * duration * sonar.config.sample_rate)))

//! Signal analysis for the paper's figures, off the loop: power spectra (Welch), the
//! frequency response between two signals (the H1 estimate), and the two measures the
//! tuning and the sweeps use, the chattering of a command and the noise of a response.
//!
//! Everything here runs on recorded runs after they end; it allocates freely.

use rustfft::FftPlanner;
use rustfft::num_complex::Complex64;

/// A one-sided spectrum: `freq_hz[i]` and its value.
#[derive(Debug, Clone, PartialEq)]
pub struct Spectrum {
    pub freq_hz: Vec<f64>,
    pub value: Vec<f64>,
}

/// A frequency response: magnitude and coherence at each frequency.
#[derive(Debug, Clone, PartialEq)]
pub struct Response {
    pub freq_hz: Vec<f64>,
    /// |H1(f)| = |S_xy| / S_xx.
    pub magnitude: Vec<f64>,
    /// γ²(f) = |S_xy|² / (S_xx·S_yy), in [0, 1] (near 1 whatever the signals with few
    /// segments).
    pub coherence: Vec<f64>,
    /// S_xx, the input's density: where it is small the estimate is not a measurement.
    pub input_psd: Vec<f64>,
}

/// The window each segment is multiplied by.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Window {
    /// Hann: little leakage for any signal.
    Hann,
    /// None: no leakage at all for a periodic signal whose period the segment spans.
    Rectangular,
}

/// The Hann window of length `n` (periodic form, for spectral averaging).
fn hann(n: usize) -> Vec<f64> {
    (0..n)
        .map(|i| 0.5 - 0.5 * (2.0 * std::f64::consts::PI * i as f64 / n as f64).cos())
        .collect()
}

/// Welch's averaged periodogram segments: each segment of `seg` samples, 50 % overlap,
/// mean removed, windowed, transformed. Returns the transforms and the window's power
/// Σw².
fn segments(x: &[f64], seg: usize, window: Window) -> (Vec<Vec<Complex64>>, f64) {
    assert!(
        seg >= 8 && seg <= x.len(),
        "segment of {seg} samples for {} samples",
        x.len()
    );
    let w = match window {
        Window::Hann => hann(seg),
        Window::Rectangular => vec![1.0; seg],
    };
    let power: f64 = w.iter().map(|v| v * v).sum();
    let fft = FftPlanner::new().plan_fft_forward(seg);
    let step = seg / 2;
    let mut out = Vec::new();
    let mut start = 0;
    while start + seg <= x.len() {
        let part = &x[start..start + seg];
        let mean = part.iter().sum::<f64>() / seg as f64;
        let mut buf: Vec<Complex64> = part
            .iter()
            .zip(&w)
            .map(|(v, w)| Complex64::new((v - mean) * w, 0.0))
            .collect();
        fft.process(&mut buf);
        out.push(buf);
        start += step;
    }
    (out, power)
}

/// The one-sided power spectral density of `x` sampled at `fs_hz`, unit²/Hz, by Welch's
/// method with segments of `seg` samples. Its integral over frequency is the variance.
pub fn psd(x: &[f64], fs_hz: f64, seg: usize) -> Spectrum {
    cross(x, x, fs_hz, seg, Window::Hann).0
}

/// S_xx (as a [`Spectrum`]), the complex S_xy and S_yy, one-sided, by Welch.
fn cross(
    x: &[f64],
    y: &[f64],
    fs_hz: f64,
    seg: usize,
    window: Window,
) -> (Spectrum, Vec<Complex64>, Vec<f64>) {
    assert_eq!(x.len(), y.len(), "the two signals differ in length");
    let (sx, power) = segments(x, seg, window);
    let (sy, _) = segments(y, seg, window);
    let bins = seg / 2 + 1;
    let scale = 1.0 / (fs_hz * power * sx.len() as f64);
    let mut sxx = vec![0.0; bins];
    let mut syy = vec![0.0; bins];
    let mut sxy = vec![Complex64::new(0.0, 0.0); bins];
    for (a, b) in sx.iter().zip(&sy) {
        for k in 0..bins {
            sxx[k] += a[k].norm_sqr();
            syy[k] += b[k].norm_sqr();
            sxy[k] += a[k].conj() * b[k];
        }
    }
    for k in 0..bins {
        // One-sided: every bin but DC and Nyquist carries its negative twin.
        let twice = if k == 0 || (seg.is_multiple_of(2) && k == seg / 2) {
            1.0
        } else {
            2.0
        };
        sxx[k] *= scale * twice;
        syy[k] *= scale * twice;
        sxy[k] *= scale * twice;
    }
    let freq_hz = (0..bins).map(|k| k as f64 * fs_hz / seg as f64).collect();
    (
        Spectrum {
            freq_hz,
            value: sxx,
        },
        sxy,
        syy,
    )
}

/// The frequency response from `x` to `y` (both sampled at `fs_hz`), H1 = S_xy / S_xx,
/// with its coherence, by Welch with segments of `seg` samples.
pub fn response(x: &[f64], y: &[f64], fs_hz: f64, seg: usize, window: Window) -> Response {
    let (sxx, sxy, syy) = cross(x, y, fs_hz, seg, window);
    let magnitude = sxy
        .iter()
        .zip(&sxx.value)
        .map(|(c, p)| if *p > 0.0 { c.norm() / p } else { 0.0 })
        .collect();
    let coherence = sxy
        .iter()
        .zip(sxx.value.iter().zip(&syy))
        .map(|(c, (p, q))| {
            if *p > 0.0 && *q > 0.0 {
                (c.norm_sqr() / (p * q)).min(1.0)
            } else {
                0.0
            }
        })
        .collect();
    Response {
        freq_hz: sxx.freq_hz,
        magnitude,
        coherence,
        input_psd: sxx.value,
    }
}

/// Eq. (20): |ε̃/ε| of the gradient estimator at ω rad/s, a first-order high-pass with
/// its corner at K_GE.
pub fn eq20(omega: f64, k_ge: f64) -> f64 {
    let r = omega / k_ge;
    r / (1.0 + r * r).sqrt()
}

/// The chattering measure: the total variation of a command per second,
/// Σ|u(k) − u(k−1)| / ((n − 1)·L), command unit per s. A smooth command's is the size of
/// its slope; each reversal of a chattering one adds twice its amplitude.
pub fn chattering_per_s(u: &[f64], period_s: f64) -> f64 {
    if u.len() < 2 {
        return 0.0;
    }
    u.windows(2).map(|w| (w[1] - w[0]).abs()).sum::<f64>() / ((u.len() - 1) as f64 * period_s)
}

/// The noise measure of a response: the RMS of what a centred moving average over
/// `window` samples (odd) leaves of the signal, i.e. its content above about
/// 1/(window·L). On a tracking error it is the jitter of the joint around its smooth
/// motion.
pub fn high_frequency_rms(x: &[f64], window: usize) -> f64 {
    assert!(
        window % 2 == 1,
        "a centred window has an odd length, not {window}"
    );
    let half = window / 2;
    if x.len() <= 2 * half {
        return 0.0;
    }
    let mut sum: f64 = x[..window].iter().sum();
    let mut acc = 0.0;
    let mut n = 0usize;
    for c in half..x.len() - half {
        if c > half {
            sum += x[c + half] - x[c - half - 1];
        }
        let d = x[c] - sum / window as f64;
        acc += d * d;
        n += 1;
    }
    (acc / n as f64).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    /// A deterministic uniform noise in [−0.5, 0.5) (a 64-bit LCG).
    fn noise(n: usize, seed: u64) -> Vec<f64> {
        let mut s = seed;
        (0..n)
            .map(|_| {
                s = s
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                (s >> 11) as f64 / (1u64 << 53) as f64 - 0.5
            })
            .collect()
    }

    #[test]
    fn a_sine_puts_its_power_at_its_frequency_and_the_integral_is_the_variance() {
        let fs = 1000.0;
        let (f0, a) = (12.5, 3.0);
        let x: Vec<f64> = (0..16384)
            .map(|k| a * (2.0 * PI * f0 * k as f64 / fs).sin())
            .collect();
        let s = psd(&x, fs, 2048);
        let peak = s
            .value
            .iter()
            .enumerate()
            .max_by(|a, b| a.1.total_cmp(b.1))
            .map(|(k, _)| s.freq_hz[k])
            .unwrap();
        assert!((peak - f0).abs() < fs / 2048.0, "peak at {peak} Hz");
        let df = fs / 2048.0;
        let power: f64 = s.value.iter().sum::<f64>() * df;
        // The variance of a sine of amplitude a is a²/2.
        assert!(
            (power - a * a / 2.0).abs() < 0.02 * a * a / 2.0,
            "power {power}"
        );
    }

    #[test]
    fn white_noise_has_a_flat_density_at_its_variance_over_the_band() {
        let fs = 1000.0;
        let x = noise(1 << 16, 7);
        let s = psd(&x, fs, 1024);
        // Uniform in [−0.5, 0.5): variance 1/12 spread over fs/2.
        let level = (1.0 / 12.0) / (fs / 2.0);
        let inner = &s.value[5..s.value.len() - 5];
        let mean = inner.iter().sum::<f64>() / inner.len() as f64;
        assert!(
            (mean - level).abs() < 0.03 * level,
            "mean {mean} against {level}"
        );
        assert!(inner.iter().all(|v| *v > 0.5 * level && *v < 1.6 * level));
    }

    #[test]
    fn the_response_of_a_known_first_order_filter_is_measured_within_one_percent() {
        // y(k) = a·y(k−1) + (1 − a)·x(k): a low-pass whose exact response is known.
        let fs = 1000.0;
        let a: f64 = 0.95;
        let x = noise(1 << 16, 3);
        let mut y = vec![0.0; x.len()];
        for k in 1..x.len() {
            y[k] = a * y[k - 1] + (1.0 - a) * x[k];
        }
        let r = response(&x, &y, fs, 4096, Window::Hann);
        for (k, f) in r.freq_hz.iter().enumerate().skip(1).step_by(37) {
            let w = 2.0 * PI * f / fs;
            let z = Complex64::from_polar(1.0, -w);
            let exact = ((1.0 - a) / (Complex64::new(1.0, 0.0) - a * z)).norm();
            assert!(
                (r.magnitude[k] - exact).abs() < 0.01 * exact,
                "{f} Hz: {} against {exact}",
                r.magnitude[k]
            );
            assert!(r.coherence[k] > 0.99);
        }
    }

    #[test]
    fn eq20_is_a_high_pass_with_its_corner_at_k_ge() {
        assert!((eq20(50.0, 50.0) - 1.0 / 2f64.sqrt()).abs() < 1e-12);
        assert!(eq20(0.5, 50.0) < 0.011);
        assert!(eq20(5000.0, 50.0) > 0.9999);
    }

    #[test]
    fn chattering_counts_every_reversal_and_a_ramp_only_its_slope() {
        let ramp: Vec<f64> = (0..1001).map(|k| k as f64 * 0.002).collect();
        assert!((chattering_per_s(&ramp, 1e-3) - 2.0).abs() < 1e-9);
        let square: Vec<f64> = (0..1001)
            .map(|k| if k % 2 == 0 { 1.0 } else { -1.0 })
            .collect();
        assert!((chattering_per_s(&square, 1e-3) - 2000.0).abs() < 1e-9);
    }

    #[test]
    fn the_noise_measure_ignores_a_smooth_signal_and_finds_added_noise() {
        let smooth: Vec<f64> = (0..4000).map(|k| (k as f64 * 1e-3).sin()).collect();
        // A curve leaves only its curvature over the window: (5 ms)²·|x″|/6 at most.
        assert!(high_frequency_rms(&smooth, 11) < 5e-6);
        let n = noise(4000, 9);
        let noisy: Vec<f64> = smooth.iter().zip(&n).map(|(s, n)| s + 0.01 * n).collect();
        let rms = high_frequency_rms(&noisy, 11);
        // 0.01·U(−0.5, 0.5) has RMS 0.01/√12; the moving average keeps a tenth of it.
        let expected = 0.01 / 12f64.sqrt() * (1.0 - 1.0 / 11.0f64).sqrt();
        assert!(
            (rms - expected).abs() < 0.1 * expected,
            "{rms} against {expected}"
        );
    }
}

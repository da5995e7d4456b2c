//! Per-frame latency and throughput of a run (`quadbev run`'s closing summary): what a frame
//! costs from its images to its decoded result, and how many frames a second the sequence
//! sustained.

use serde::Serialize;

/// Latency figures over the frames of one run, in seconds; `fps` is frames per second of the
/// whole sequence (frames over the summed latencies, so the frames' own work only: no image
/// rendering or loading).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct LatencySummary {
    /// Frames measured.
    pub frames: usize,
    /// Mean latency.
    pub mean: f64,
    /// Median latency (the mean of the two middle frames for an even count).
    pub median: f64,
    /// Fastest frame.
    pub min: f64,
    /// Slowest frame.
    pub max: f64,
    /// Frames per second: `frames / sum`.
    pub fps: f64,
}

impl LatencySummary {
    /// The summary of per-frame latencies `seconds`; `None` when there are none or any is
    /// not finite and positive.
    pub fn of(seconds: &[f64]) -> Option<Self> {
        if seconds.is_empty() || !seconds.iter().all(|s| s.is_finite() && *s > 0.0) {
            return None;
        }
        let mut s = seconds.to_vec();
        s.sort_by(f64::total_cmp);
        let n = s.len();
        let sum: f64 = s.iter().sum();
        let median = if n % 2 == 1 {
            s[n / 2]
        } else {
            (s[n / 2 - 1] + s[n / 2]) / 2.0
        };
        Some(Self {
            frames: n,
            mean: sum / n as f64,
            median,
            min: s[0],
            max: s[n - 1],
            fps: n as f64 / sum,
        })
    }

    /// One line: `N frames: latency mean / median / min / max ms, F frames/s`.
    pub fn line(&self) -> String {
        format!(
            "{} frames: latency mean {:.2} ms, median {:.2}, min {:.2}, max {:.2}; {:.1} frames/s",
            self.frames,
            self.mean * 1e3,
            self.median * 1e3,
            self.min * 1e3,
            self.max * 1e3,
            self.fps
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_hand_worked_sequence() {
        // 10, 20, 30, 40 ms: mean 25, median 25, 4 frames in 0.1 s = 40 frames/s.
        let s = LatencySummary::of(&[0.04, 0.01, 0.03, 0.02]).unwrap();
        assert_eq!((s.frames, s.min, s.max), (4, 0.01, 0.04));
        assert!((s.mean - 0.025).abs() < 1e-12 && (s.median - 0.025).abs() < 1e-12);
        assert!((s.fps - 40.0).abs() < 1e-9);
        let odd = LatencySummary::of(&[0.5, 0.1, 0.2]).unwrap();
        assert_eq!(odd.median, 0.2);
        assert!(s.line().contains("40.0 frames/s"), "{}", s.line());
    }

    #[test]
    fn no_frames_or_a_bad_time_gives_no_summary() {
        assert_eq!(LatencySummary::of(&[]), None);
        assert_eq!(LatencySummary::of(&[0.1, f64::NAN]), None);
        assert_eq!(LatencySummary::of(&[0.1, 0.0]), None);
    }
}

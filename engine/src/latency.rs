//! Wake-up lateness of a real-time loop: how late each wake-up came after
//! its deadline, counted in a histogram of logarithmic buckets from 1 µs to
//! 100 ms — ten a decade, so each bucket spans a factor of 10^0.1 ≈ 1.26 —
//! with one bucket below 1 µs and one from 100 ms up. The counts live in a
//! fixed array: recording a wake-up is a few comparisons and an increment,
//! and allocates nothing on the control thread. Quantiles are read as the
//! upper edge of the bucket that holds them (never above the largest
//! lateness seen), so a reported p99.9 is an upper bound within one
//! bucket's width; the maximum is exact.
//!
//! The histogram is what the manifest and the report of a real-time
//! session give (p50, p99, p99.9, max, overruns) and what the live
//! monitor's header shows.

use crate::math;
use serde::Serialize;

/// Decades the logarithmic buckets span: 1 µs to 100 ms.
pub const DECADES: usize = 5;
/// Buckets per decade.
pub const PER_DECADE: usize = 10;
/// Every bucket: below 1 µs, the logarithmic ones, and 100 ms and up.
pub const BUCKETS: usize = DECADES * PER_DECADE + 2;

/// The lower edge of bucket `i`, ns (bucket 0 starts at 0; bucket `i` ≥ 1
/// at 1 µs × 10^((i−1)/10)).
pub fn lower_edge_ns(i: usize) -> u64 {
    match i {
        0 => 0,
        _ => edge_ns(i - 1),
    }
}

/// The upper edge of bucket `i`, ns (none for the last, which is open).
pub fn upper_edge_ns(i: usize) -> Option<u64> {
    (i + 1 < BUCKETS).then(|| edge_ns(i))
}

/// 1 µs × 10^(k/10), ns, rounded: the k-th logarithmic edge (k = 0 is 1 µs,
/// k = 50 is 100 ms).
fn edge_ns(k: usize) -> u64 {
    (1000.0 * math::powf(10f64, k as f64 / PER_DECADE as f64)).round() as u64
}

/// The bucket a lateness of `ns` falls in.
fn bucket(ns: u64) -> usize {
    if ns < edge_ns(0) {
        return 0;
    }
    if ns >= edge_ns(DECADES * PER_DECADE) {
        return BUCKETS - 1;
    }
    // The logarithm's guess, then the edges themselves decide (rounding
    // must not move a value across an edge).
    let mut k = (math::log10(ns as f64 / 1000.0) * PER_DECADE as f64).floor() as usize;
    k = k.min(DECADES * PER_DECADE - 1);
    while k > 0 && ns < edge_ns(k) {
        k -= 1;
    }
    while ns >= edge_ns(k + 1) {
        k += 1;
    }
    k + 1
}

/// Lateness counts in logarithmic buckets, and the largest seen.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Histogram {
    counts: [u64; BUCKETS],
    samples: u64,
    max_ns: u64,
}

impl Default for Histogram {
    fn default() -> Histogram {
        Histogram::new()
    }
}

impl Histogram {
    /// An empty histogram.
    pub fn new() -> Histogram {
        Histogram {
            counts: [0; BUCKETS],
            samples: 0,
            max_ns: 0,
        }
    }

    /// Count one wake-up `ns` late.
    pub fn record_ns(&mut self, ns: u64) {
        self.counts[bucket(ns)] += 1;
        self.samples += 1;
        self.max_ns = self.max_ns.max(ns);
    }

    /// Wake-ups counted.
    pub fn samples(&self) -> u64 {
        self.samples
    }

    /// The largest lateness counted, ns.
    pub fn max_ns(&self) -> u64 {
        self.max_ns
    }

    /// The count of bucket `i`.
    pub fn count(&self, i: usize) -> u64 {
        self.counts[i]
    }

    /// The `q` quantile (0 < q ≤ 1), ns: the upper edge of the bucket that
    /// holds the ⌈q·n⌉-th smallest lateness, or the largest seen when that
    /// is lower. None when nothing was counted.
    pub fn quantile_ns(&self, q: f64) -> Option<u64> {
        if self.samples == 0 {
            return None;
        }
        let rank = ((q * self.samples as f64).ceil() as u64).clamp(1, self.samples);
        let mut seen = 0;
        for (i, c) in self.counts.iter().enumerate() {
            seen += c;
            if seen >= rank {
                return Some(upper_edge_ns(i).map_or(self.max_ns, |u| u.min(self.max_ns)));
            }
        }
        Some(self.max_ns)
    }

    /// Add `other`'s counts to these.
    pub fn merge(&mut self, other: &Histogram) {
        for (a, b) in self.counts.iter_mut().zip(other.counts.iter()) {
            *a += b;
        }
        self.samples += other.samples;
        self.max_ns = self.max_ns.max(other.max_ns);
    }

    /// Its summary, with `overruns` (deadlines the loop missed).
    pub fn summary(&self, overruns: u64) -> Summary {
        let us = |q: f64| self.quantile_ns(q).map_or(0.0, |ns| ns as f64 / 1000.0);
        Summary {
            wakeups: self.samples,
            overruns,
            p50_us: us(0.5),
            p99_us: us(0.99),
            p99_9_us: us(0.999),
            max_us: self.max_ns as f64 / 1000.0,
            buckets: (0..BUCKETS)
                .filter(|i| self.counts[*i] > 0)
                .map(|i| Bucket {
                    from_us: lower_edge_ns(i) as f64 / 1000.0,
                    to_us: upper_edge_ns(i).map(|u| u as f64 / 1000.0),
                    count: self.counts[i],
                })
                .collect(),
        }
    }

    /// What the live monitor shows of it now.
    pub fn live(&self, overruns: u64) -> Live {
        Live {
            wakeups: self.samples,
            overruns,
            p99_9_us: self.quantile_ns(0.999).map_or(0.0, |ns| ns as f64 / 1000.0),
            max_us: self.max_ns as f64 / 1000.0,
        }
    }
}

/// A loop's lateness as the manifest and the report give it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Summary {
    /// Wake-ups counted.
    pub wakeups: u64,
    /// Deadlines already past when the loop came to wait for them.
    pub overruns: u64,
    /// Median lateness, µs (a bucket's upper edge).
    pub p50_us: f64,
    /// 99th percentile, µs.
    pub p99_us: f64,
    /// 99.9th percentile, µs.
    pub p99_9_us: f64,
    /// The largest, µs (exact).
    pub max_us: f64,
    /// Every bucket with a count: from, to (none: open), count.
    pub buckets: Vec<Bucket>,
}

/// One bucket of a [`Summary`].
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Bucket {
    /// Lower edge, µs.
    pub from_us: f64,
    /// Upper edge, µs (none for the last bucket, 100 ms and up).
    pub to_us: Option<f64>,
    /// Wake-ups in it.
    pub count: u64,
}

impl Summary {
    /// In one line: `p50 … p99 … p99.9 … max … µs; N overruns in M wake-ups`.
    pub fn line(&self) -> String {
        format!(
            "wake-up lateness p50 {} p99 {} p99.9 {} max {}; {} overrun{} in {} wake-ups",
            duration_text(self.p50_us),
            duration_text(self.p99_us),
            duration_text(self.p99_9_us),
            duration_text(self.max_us),
            self.overruns,
            if self.overruns == 1 { "" } else { "s" },
            self.wakeups
        )
    }
}

/// A lateness in µs as text: µs below 1 ms, else ms.
pub fn duration_text(us: f64) -> String {
    if us < 1000.0 {
        format!("{us:.0} us")
    } else {
        format!("{:.1} ms", us / 1000.0)
    }
}

/// What the live monitor shows of a loop's lateness.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Live {
    /// Wake-ups so far.
    pub wakeups: u64,
    /// Overruns so far.
    pub overruns: u64,
    /// 99.9th percentile so far, µs.
    pub p99_9_us: f64,
    /// The largest so far, µs.
    pub max_us: f64,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_buckets_are_ten_a_decade_from_one_microsecond_to_a_hundred_milliseconds() {
        assert_eq!(BUCKETS, 52);
        assert_eq!(upper_edge_ns(0), Some(1_000));
        assert_eq!(lower_edge_ns(1), 1_000);
        assert_eq!(upper_edge_ns(10), Some(10_000), "a decade on");
        assert_eq!(upper_edge_ns(50), Some(100_000_000));
        assert_eq!(upper_edge_ns(51), None, "the last is open");
        // Every edge in order, each a factor 10^0.1 on.
        for i in 1..BUCKETS - 1 {
            let (lo, hi) = (lower_edge_ns(i), upper_edge_ns(i).unwrap());
            assert!(hi > lo, "{i}");
            assert!(
                (hi as f64 / lo as f64 - math::powf(10f64, 0.1)).abs() < 1e-3,
                "{i}"
            );
        }
        // A value on an edge belongs to the bucket it opens.
        for i in 1..BUCKETS {
            assert_eq!(bucket(lower_edge_ns(i)), i, "{i}");
            assert_eq!(bucket(lower_edge_ns(i) - 1), i - 1, "{i}");
        }
        assert_eq!(bucket(0), 0);
        assert_eq!(bucket(u64::MAX), BUCKETS - 1);
    }

    #[test]
    fn quantiles_are_bucket_upper_edges_never_above_the_largest() {
        let mut h = Histogram::new();
        assert_eq!(h.quantile_ns(0.5), None);
        // 998 wake-ups 20 µs late, one at 3 ms, one at 7 ms.
        for _ in 0..998 {
            h.record_ns(20_000);
        }
        h.record_ns(3_000_000);
        h.record_ns(7_000_000);
        assert_eq!(h.samples(), 1000);
        // 20 µs lies in [19.95, 25.12) µs.
        assert_eq!(h.quantile_ns(0.5), Some(25_119));
        assert_eq!(h.quantile_ns(0.99), Some(25_119));
        // The 999th is the 3 ms one: [2.51, 3.16) ms.
        assert_eq!(h.quantile_ns(0.999), Some(3_162_278));
        // The 1000th, 7 ms, is the largest: its bucket's edge would be 7.94 ms.
        assert_eq!(h.quantile_ns(1.0), Some(7_000_000));
        let s = h.summary(2);
        assert_eq!((s.wakeups, s.overruns, s.max_us), (1000, 2, 7000.0));
        assert_eq!(s.buckets.len(), 3);
        assert_eq!(s.buckets.iter().map(|b| b.count).sum::<u64>(), 1000);
        assert_eq!(
            s.line(),
            "wake-up lateness p50 25 us p99 25 us p99.9 3.2 ms max 7.0 ms; 2 overruns in 1000 wake-ups"
        );
        let live = h.live(2);
        assert_eq!((live.p99_9_us, live.max_us), (3162.278, 7000.0));
    }

    #[test]
    fn histograms_merge_as_if_counted_together() {
        let (mut a, mut b, mut all) = (Histogram::new(), Histogram::new(), Histogram::new());
        for k in 0..5000u64 {
            let ns = (k * 7919) % 2_000_000;
            if k % 3 == 0 {
                a.record_ns(ns);
            } else {
                b.record_ns(ns);
            }
            all.record_ns(ns);
        }
        a.merge(&b);
        assert_eq!(a, all);
    }
}

//! A small deterministic random source for simulated bodies and sensor noise.
//! SplitMix64 (Steele, Lea & Flood 2014) for the integers; Gaussian samples by
//! the ziggurat method of Marsaglia & Tsang (2000, J. Stat. Softw. 5(8)) in
//! the floating-point form of Doornik (2005), 128 layers: nearly every sample
//! costs one 64-bit draw and a multiply, which matters because every simulated
//! sensor draws noise on every control tick. The same seed gives the same
//! stream on every run, which dry-run determinism (contract 3) relies on.

use crate::math;
use std::sync::OnceLock;

/// Number of ziggurat layers.
const LAYERS: usize = 128;
/// Start of the tail, R, for 128 layers (Marsaglia & Tsang 2000).
const TAIL: f64 = 3.442_619_855_899;
/// Area of every layer, V, for 128 layers (Marsaglia & Tsang 2000).
const AREA: f64 = 9.912_563_035_262_17e-3;

/// Unnormalised standard normal density, exp(−x²/2).
fn density(x: f64) -> f64 {
    math::exp(-0.5 * x * x)
}

/// Layer edges x[0..=LAYERS] and the density at each, built once.
/// x[0] = V/f(R) is the width of the base layer's rectangle of area V (the
/// part beyond R is the tail), x[1] = R, x[i+1] = f⁻¹(V/x[i] + f(x[i])),
/// x[LAYERS] = 0.
#[derive(Debug)]
struct Ziggurat {
    x: [f64; LAYERS + 1],
    f: [f64; LAYERS + 1],
}

fn ziggurat() -> &'static Ziggurat {
    static TABLE: OnceLock<Ziggurat> = OnceLock::new();
    TABLE.get_or_init(|| {
        let mut x = [0.0; LAYERS + 1];
        x[0] = AREA / density(TAIL);
        x[1] = TAIL;
        for i in 1..LAYERS - 1 {
            x[i + 1] = (-2.0 * math::ln(AREA / x[i] + density(x[i]))).sqrt();
        }
        x[LAYERS] = 0.0;
        let mut f = [0.0; LAYERS + 1];
        for (fi, xi) in f.iter_mut().zip(&x) {
            *fi = density(*xi);
        }
        Ziggurat { x, f }
    })
}

/// Deterministic pseudo-random generator.
#[derive(Debug, Clone)]
pub struct Rng {
    state: u64,
    table: &'static Ziggurat,
}

impl Rng {
    /// A generator seeded with `seed`.
    pub fn new(seed: u64) -> Rng {
        Rng {
            state: seed ^ 0x9E37_79B9_7F4A_7C15,
            table: ziggurat(),
        }
    }

    /// Derive an independent stream (e.g. one per device) from this seed.
    pub fn fork(seed: u64, stream: u64) -> Rng {
        let mut r = Rng::new(seed.wrapping_add(stream.wrapping_mul(0xD1B5_4A32_D192_ED03)));
        r.next_u64();
        r
    }

    /// Next 64 random bits.
    #[inline]
    pub fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in [0, 1).
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Standard normal sample (ziggurat, see the module docs). The common
    /// case — a point inside the rectangle wholly under the curve, about 99 %
    /// of draws with 128 layers — is inlined; the wedges and the tail are
    /// sampled out of line.
    #[inline(always)]
    pub fn gauss(&mut self) -> f64 {
        let (i, u, x) = self.layer_point();
        if x.abs() < self.table.x[i + 1] {
            x
        } else {
            self.gauss_edge(i, u, x)
        }
    }

    /// One 64-bit draw as a layer `i` (bits 0..7), a position `u` in [−1, 1)
    /// (bits 11..64) and the point `x = u·x[i]`.
    #[inline(always)]
    fn layer_point(&mut self) -> (usize, f64, f64) {
        let bits = self.next_u64();
        let i = (bits as usize) & (LAYERS - 1);
        let u = 2.0 * ((bits >> 11) as f64 * (1.0 / (1u64 << 53) as f64)) - 1.0;
        (i, u, u * self.table.x[i])
    }

    /// The rest of a ziggurat draw that fell outside layer `i`'s inner
    /// rectangle at `x` (from `u` in [−1, 1)): the wedge, the tail, or a
    /// fresh draw.
    #[cold]
    #[inline(never)]
    fn gauss_edge(&mut self, mut i: usize, mut u: f64, mut x: f64) -> f64 {
        let z = self.table;
        loop {
            if i == 0 {
                // The tail beyond R (Marsaglia 1964).
                loop {
                    let a = -math::ln(self.uniform().max(f64::MIN_POSITIVE)) / TAIL;
                    let b = -math::ln(self.uniform().max(f64::MIN_POSITIVE));
                    if 2.0 * b > a * a {
                        return if u < 0.0 { -(TAIL + a) } else { TAIL + a };
                    }
                }
            }
            // The wedge between the rectangle and the curve.
            let y = z.f[i + 1] + self.uniform() * (z.f[i] - z.f[i + 1]);
            if y < density(x) {
                return x;
            }
            // Rejected: draw again.
            (i, u, x) = self.layer_point();
            if x.abs() < z.x[i + 1] {
                return x;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ziggurat_table_closes_at_the_top() {
        let z = ziggurat();
        // Each layer has the same area V: x[i]·(f[i+1] − f[i]) for the upper
        // layers; the recursion must land at the mode (x ≈ 0) after 127 steps.
        for i in 1..LAYERS - 1 {
            let area = z.x[i] * (z.f[i + 1] - z.f[i]);
            assert!((area - AREA).abs() < 1e-9, "layer {i}: {area}");
        }
        assert!(z.x[LAYERS - 1] < 0.3, "{}", z.x[LAYERS - 1]);
        assert!((z.x[LAYERS - 1] * (1.0 - z.f[LAYERS - 1]) - AREA).abs() < 1e-6);
    }

    #[test]
    fn same_seed_same_stream_and_normal_distribution() {
        let mut a = Rng::new(7);
        let mut b = Rng::new(7);
        let n = 1_000_000;
        let (mut sum, mut sq) = (0.0, 0.0);
        // Counts of |x| below 0.5, 1, 2 and beyond 3 and 3.5 (the tail).
        let mut counts = [0u32; 5];
        for _ in 0..n {
            let x = a.gauss();
            assert_eq!(x.to_bits(), b.gauss().to_bits());
            sum += x;
            sq += x * x;
            let m = x.abs();
            counts[0] += u32::from(m < 0.5);
            counts[1] += u32::from(m < 1.0);
            counts[2] += u32::from(m < 2.0);
            counts[3] += u32::from(m > 3.0);
            counts[4] += u32::from(m > 3.5);
        }
        let mean = sum / n as f64;
        let var = sq / n as f64 - mean * mean;
        assert!(mean.abs() < 0.005, "mean {mean}");
        assert!((var - 1.0).abs() < 0.005, "var {var}");
        // Normal probabilities (2Φ(k) − 1 and tails), within 5 binomial σ.
        let expect = [0.382_925, 0.682_689, 0.954_500, 0.002_700, 0.000_465];
        for (c, p) in counts.iter().zip(expect) {
            let got = *c as f64 / n as f64;
            let sigma = (p * (1.0 - p) / n as f64).sqrt();
            assert!((got - p).abs() < 5.0 * sigma, "expected {p}, got {got}");
        }
    }
}

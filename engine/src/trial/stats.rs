//! The statistics a trial report gives: five-number summaries of a metric
//! over the patients, Spearman's rank correlation, and the rank-biserial
//! correlation that says how well a parameter separates two groups. Plain
//! code over a few thousand values, written out so that every number is
//! reproducible from this file alone.

use serde::Serialize;

/// A distribution over the patients: min, 5th percentile, median, 95th
/// percentile, max (linear interpolation between order statistics, the
/// "type 7" of Hyndman & Fan 1996), of the `n` finite values.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Spread {
    /// Finite values counted.
    pub n: usize,
    /// Smallest.
    pub min: f64,
    /// 5th percentile.
    pub p5: f64,
    /// Median.
    pub median: f64,
    /// 95th percentile.
    pub p95: f64,
    /// Largest.
    pub max: f64,
}

impl Spread {
    /// The spread of the finite values among `values` (None if there are none).
    pub fn of(values: impl IntoIterator<Item = f64>) -> Option<Spread> {
        let mut v: Vec<f64> = values.into_iter().filter(|x| x.is_finite()).collect();
        if v.is_empty() {
            return None;
        }
        v.sort_by(f64::total_cmp);
        Some(Spread {
            n: v.len(),
            min: v[0],
            p5: quantile(&v, 0.05),
            median: quantile(&v, 0.5),
            p95: quantile(&v, 0.95),
            max: v[v.len() - 1],
        })
    }
}

/// The `q` quantile of sorted, non-empty `v` (type 7).
pub fn quantile(v: &[f64], q: f64) -> f64 {
    let h = (v.len() - 1) as f64 * q;
    let lo = h.floor() as usize;
    let hi = (lo + 1).min(v.len() - 1);
    v[lo] + (h - lo as f64) * (v[hi] - v[lo])
}

/// Ranks from 1, ties given their mean rank.
fn ranks(v: &[f64]) -> Vec<f64> {
    let mut order: Vec<usize> = (0..v.len()).collect();
    order.sort_by(|a, b| v[*a].total_cmp(&v[*b]));
    let mut r = vec![0.0; v.len()];
    let mut i = 0;
    while i < order.len() {
        let mut j = i;
        while j + 1 < order.len() && v[order[j + 1]] == v[order[i]] {
            j += 1;
        }
        let mean = (i + j) as f64 / 2.0 + 1.0;
        for k in &order[i..=j] {
            r[*k] = mean;
        }
        i = j + 1;
    }
    r
}

/// Spearman's rank correlation of the pairs whose both values are finite
/// (None for fewer than 3 pairs, or a constant side).
pub fn spearman(x: &[f64], y: &[f64]) -> Option<f64> {
    let (a, b): (Vec<f64>, Vec<f64>) = x
        .iter()
        .zip(y)
        .filter(|(a, b)| a.is_finite() && b.is_finite())
        .map(|(a, b)| (*a, *b))
        .unzip();
    if a.len() < 3 {
        return None;
    }
    pearson(&ranks(&a), &ranks(&b))
}

fn pearson(a: &[f64], b: &[f64]) -> Option<f64> {
    let n = a.len() as f64;
    let (ma, mb) = (a.iter().sum::<f64>() / n, b.iter().sum::<f64>() / n);
    let (mut sab, mut saa, mut sbb) = (0.0, 0.0, 0.0);
    for (x, y) in a.iter().zip(b) {
        sab += (x - ma) * (y - mb);
        saa += (x - ma) * (x - ma);
        sbb += (y - mb) * (y - mb);
    }
    if saa <= 0.0 || sbb <= 0.0 {
        return None;
    }
    Some(sab / (saa * sbb).sqrt())
}

/// The rank-biserial correlation of `x` between the patients in the group
/// (`in_group` true) and the others: 2·AUC − 1, where AUC is the chance
/// that a patient of the group has the larger value (ties count half; the
/// Mann–Whitney U over the product of the group sizes). +1: every member
/// of the group lies above every other patient; −1: below; 0: no
/// separation. None when either group has no finite value.
pub fn rank_biserial(x: &[f64], in_group: &[bool]) -> Option<f64> {
    let finite = || x.iter().zip(in_group).filter(|(v, _)| v.is_finite());
    let group: Vec<f64> = finite().filter(|(_, g)| **g).map(|(v, _)| *v).collect();
    let others: Vec<f64> = finite().filter(|(_, g)| !**g).map(|(v, _)| *v).collect();
    if group.is_empty() || others.is_empty() {
        return None;
    }
    let all: Vec<f64> = group.iter().chain(&others).copied().collect();
    let r = ranks(&all);
    let (n1, n2) = (group.len() as f64, others.len() as f64);
    let rank_sum: f64 = r[..group.len()].iter().sum();
    let u = rank_sum - n1 * (n1 + 1.0) / 2.0;
    Some(2.0 * u / (n1 * n2) - 1.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_interpolate_between_order_statistics() {
        let s = Spread::of((1..=101).map(f64::from)).unwrap();
        assert_eq!(
            (s.min, s.p5, s.median, s.p95, s.max),
            (1.0, 6.0, 51.0, 96.0, 101.0)
        );
        let s = Spread::of([4.0, 1.0, f64::NAN, 2.0, 3.0]).unwrap();
        assert_eq!(s.n, 4);
        assert!((s.median - 2.5).abs() < 1e-12);
        assert!((s.p5 - 1.15).abs() < 1e-12);
        assert!(Spread::of([f64::NAN]).is_none());
    }

    #[test]
    fn spearman_sees_order_not_scale() {
        let x = [1.0, 2.0, 3.0, 4.0, 5.0];
        let y = [1.0, 8.0, 27.0, 64.0, 125.0];
        assert!((spearman(&x, &y).unwrap() - 1.0).abs() < 1e-12);
        let rev: Vec<f64> = y.iter().rev().copied().collect();
        assert!((spearman(&x, &rev).unwrap() + 1.0).abs() < 1e-12);
        // A textbook case with a tie: ranks (1, 2.5, 2.5, 4) against (1..4).
        let r = spearman(&[1.0, 2.0, 2.0, 3.0], &[1.0, 2.0, 3.0, 4.0]).unwrap();
        assert!((r - 0.948_683_298_050_513_8).abs() < 1e-12, "{r}");
        assert!(spearman(&[1.0, 1.0, 1.0], &[1.0, 2.0, 3.0]).is_none());
    }

    #[test]
    fn rank_biserial_is_one_for_a_clean_split_and_zero_for_none() {
        let x = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0];
        let top = [false, false, false, true, true, true];
        assert_eq!(rank_biserial(&x, &top), Some(1.0));
        let bottom = [true, true, true, false, false, false];
        assert_eq!(rank_biserial(&x, &bottom), Some(-1.0));
        let mixed = [true, false, false, true, true, false];
        // U = (1 + 4 + 5) − 6 = 4 of 9: 2·4/9 − 1.
        assert!((rank_biserial(&x, &mixed).unwrap() - (8.0 / 9.0 - 1.0)).abs() < 1e-12);
        assert_eq!(rank_biserial(&x, &[false; 6]), None);
    }
}

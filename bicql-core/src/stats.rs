//! Summary statistics used by the learners, the audit, results and figures — one place, with
//! each convention stated.
//!
//! Two standard deviations are in use, on purpose:
//! * [`mean_std`] divides by n (the population std): a *description* of a fixed set, such as a
//!   reward's spread over the dataset it was learned from (the scale a [`crate::reward::RewardModel`]
//!   divides by) or over one policy's episodes.
//! * [`mean_sd_sample`] divides by n − 1 (the sample std): an *estimate* of the spread across
//!   independent repetitions, such as seeds of a grid cell; 0 for a single value.
//!
//! ```
//! use bicql_core::stats::{mean_std, mean_sd_sample, spearman};
//! assert_eq!(mean_std(&[1.0, 3.0]), (2.0, 1.0));
//! assert_eq!(mean_sd_sample(&[1.0, 3.0]), (2.0, 2f64.sqrt()));
//! assert_eq!(spearman(&[1.0, 2.0, 3.0], &[10.0, 20.0, 25.0]), 1.0);
//! ```

/// Mean and population standard deviation (divides by n); `(NaN, NaN)` for no values.
pub fn mean_std(values: &[f64]) -> (f64, f64) {
    if values.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    let n = values.len() as f64;
    let mean = values.iter().sum::<f64>() / n;
    (mean, (values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n).sqrt())
}

/// Mean and sample standard deviation (divides by n − 1; 0 for one value); `(NaN, NaN)` for
/// no values.
pub fn mean_sd_sample(values: &[f64]) -> (f64, f64) {
    if values.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    let n = values.len() as f64;
    let mean = values.iter().sum::<f64>() / n;
    let var = if values.len() > 1 { values.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0) } else { 0.0 };
    (mean, var.sqrt())
}

/// `mean ± sd` of [`mean_sd_sample`] to one decimal, for tables over seeds: the mean alone for
/// one value (one seed has no spread to show), `-` for none.
///
/// ```
/// use bicql_core::stats::mean_sd_text;
/// assert_eq!(mean_sd_text(&[1.0, 3.0]), "2.0 ± 1.4");
/// assert_eq!(mean_sd_text(&[4.0]), "4.0");
/// assert_eq!(mean_sd_text(&[]), "-");
/// ```
pub fn mean_sd_text(values: &[f64]) -> String {
    match values.len() {
        0 => "-".into(),
        1 => format!("{:.1}", values[0]),
        _ => {
            let (m, sd) = mean_sd_sample(values);
            format!("{m:.1} ± {sd:.1}")
        }
    }
}

/// Pearson correlation; NaN when either side is constant.
pub fn pearson(x: &[f64], y: &[f64]) -> f64 {
    let (mx, sx) = mean_std(x);
    let (my, sy) = mean_std(y);
    let cov = x.iter().zip(y).map(|(a, b)| (a - mx) * (b - my)).sum::<f64>() / x.len() as f64;
    cov / (sx * sy)
}

/// 0-based ranks, ties sharing their average rank.
pub fn ranks(x: &[f64]) -> Vec<f64> {
    let mut order: Vec<usize> = (0..x.len()).collect();
    order.sort_by(|&a, &b| x[a].total_cmp(&x[b]));
    let mut r = vec![0.0; x.len()];
    let mut i = 0;
    while i < order.len() {
        let mut j = i;
        while j + 1 < order.len() && x[order[j + 1]] == x[order[i]] {
            j += 1;
        }
        for k in i..=j {
            r[order[k]] = (i + j) as f64 / 2.0;
        }
        i = j + 1;
    }
    r
}

/// Spearman rank correlation (average ranks for ties); NaN when either side is constant.
pub fn spearman(x: &[f64], y: &[f64]) -> f64 {
    pearson(&ranks(x), &ranks(y))
}

/// Area under the ROC curve of `scores` separating `positives` from `negatives`.
pub fn auc(positives: &[f64], negatives: &[f64]) -> f64 {
    let all: Vec<f64> = positives.iter().chain(negatives).copied().collect();
    let r = ranks(&all);
    let rank_sum: f64 = r[..positives.len()].iter().map(|x| x + 1.0).sum();
    let (p, n) = (positives.len() as f64, negatives.len() as f64);
    (rank_sum - p * (p + 1.0) / 2.0) / (p * n)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn conventions_differ_as_stated() {
        assert_eq!(mean_std(&[4.0]), (4.0, 0.0));
        assert_eq!(mean_sd_sample(&[4.0]), (4.0, 0.0));
        let (_, pop) = mean_std(&[1.0, 2.0, 3.0, 4.0]);
        let (_, sample) = mean_sd_sample(&[1.0, 2.0, 3.0, 4.0]);
        assert!((pop * pop * 4.0 - sample * sample * 3.0).abs() < 1e-12);
        assert!(mean_std(&[]).0.is_nan());
    }

    #[test]
    fn ranks_share_ties_and_correlations_see_order() {
        assert_eq!(ranks(&[3.0, 1.0, 3.0, 2.0]), vec![2.5, 0.0, 2.5, 1.0]);
        assert!((spearman(&[1.0, 2.0, 3.0], &[3.0, 2.0, 1.0]) + 1.0).abs() < 1e-12);
        assert!(pearson(&[1.0, 1.0], &[1.0, 2.0]).is_nan());
        assert_eq!(auc(&[2.0, 3.0], &[0.0, 1.0]), 1.0);
        assert_eq!(auc(&[0.0], &[1.0]), 0.0);
    }
}

//! The few numpy operations the tasks' rewards use, in numpy's order of floating-point
//! operations, so rewards match Gymnasium's to the last bit.

/// numpy's `np.sum` of a contiguous float64 array: pairwise summation with an 8-way
/// unrolled base case of at most 128 elements (numpy's `pairwise_sum`).
pub(crate) fn sum(a: &[f64]) -> f64 {
    const BLOCK: usize = 128;
    let n = a.len();
    if n < 8 {
        // numpy starts from -0.0 here so that a sum of -0.0s stays -0.0.
        let mut res = -0.0;
        for &x in a {
            res += x;
        }
        res
    } else if n <= BLOCK {
        let mut r = [a[0], a[1], a[2], a[3], a[4], a[5], a[6], a[7]];
        let mut i = 8;
        while i + 8 <= n {
            for (k, rk) in r.iter_mut().enumerate() {
                *rk += a[i + k];
            }
            i += 8;
        }
        let mut res = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]));
        for &x in &a[i..] {
            res += x;
        }
        res
    } else {
        let mut half = n / 2;
        half -= half % 8;
        sum(&a[..half]) + sum(&a[half..])
    }
}

/// `np.sum(np.square(a))`.
pub(crate) fn sum_of_squares(a: &[f64]) -> f64 {
    let mut squares = [0.0f64; 128];
    if a.len() <= squares.len() {
        for (s, x) in squares.iter_mut().zip(a) {
            *s = x * x;
        }
        sum(&squares[..a.len()])
    } else {
        sum(&a.iter().map(|x| x * x).collect::<Vec<f64>>())
    }
}

/// `np.clip(x, lo, hi)` for one element (NaN passes through, as in numpy).
pub(crate) fn clip(x: f64, lo: f64, hi: f64) -> f64 {
    if x < lo {
        lo
    } else if x > hi {
        hi
    } else {
        x
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn small_sums_are_sequential() {
        let a = [0.1, 0.2, 0.3];
        assert_eq!(sum(&a), ((-0.0 + 0.1) + 0.2) + 0.3);
        assert_eq!(sum(&[]), -0.0);
    }

    #[test]
    fn unrolled_sum_uses_eight_accumulators() {
        let a: Vec<f64> = (0..20).map(|i| 1.0 / (i as f64 + 1.0)).collect();
        let mut r = [0.0; 8];
        r.copy_from_slice(&a[..8]);
        for k in 0..8 {
            r[k] += a[8 + k];
        }
        let expected =
            (((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7])) + a[16]) + a[17] + a[18] + a[19];
        assert_eq!(sum(&a), expected);
    }

    #[test]
    fn large_sums_split_pairwise() {
        let a: Vec<f64> = (0..300).map(|i| (i as f64).sin()).collect();
        // 300 → 144 + 156, each an unrolled block.
        assert_eq!(sum(&a), sum(&a[..144]) + sum(&a[144..]));
        let naive: f64 = a.iter().sum();
        assert!((sum(&a) - naive).abs() < 1e-12);
    }

    #[test]
    fn sum_of_squares_matches_sum_of_squared_array() {
        for n in [1, 3, 6, 8, 9, 84] {
            let a: Vec<f64> = (0..n).map(|i| (i as f64 * 0.37).cos()).collect();
            let sq: Vec<f64> = a.iter().map(|x| x * x).collect();
            assert_eq!(sum_of_squares(&a), sum(&sq), "n = {n}");
        }
    }
}

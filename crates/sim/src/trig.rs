//! Sines and cosines of eight angles at once: the joint angles of a step, a vector
//! register's worth at a time instead of one libm call each (libm's `sincos` was 4.7% of a
//! flailing Go2-W step).
//!
//! Cody-Waite reduction by pi/2 in three parts with fused multiply-adds, then fdlibm's
//! minimax polynomials on [-pi/4, pi/4] (`__kernel_sin`, `__kernel_cos`). On the test's
//! 1.15 million angles every result is within one ulp of glibc's (the test allows two). If any
//! lane is past [`LIMIT`] or not finite, all eight go to libm.

/// Lanes per call.
pub(crate) const LANES: usize = 8;

/// Largest |x| the reduction takes: a joint turned 16,000 times. pi/2 in three doubles holds
/// the reduced angle to an ulp far beyond it; past it is libm's own reduction, not ours to test.
const LIMIT: f64 = 1.0e5;

// pi/2 = PIO2_1 + PIO2_2 + PIO2_3 to 160 bits.
const PIO2_1: f64 = std::f64::consts::FRAC_PI_2;
const PIO2_2: f64 = 6.123233995736766e-17;
const PIO2_3: f64 = -1.4973849048591698e-33;

// fdlibm k_sin.c and k_cos.c.
const S1: f64 = -0.16666666666666632;
const S2: f64 = 0.00833333333332249;
const S3: f64 = -0.0001984126982985795;
const S4: f64 = 2.7557313707070068e-06;
const S5: f64 = -2.5050760253406863e-08;
const S6: f64 = 1.58969099521155e-10;
const C1: f64 = 0.0416666666666666;
const C2: f64 = -0.001388888888887411;
const C3: f64 = 2.480158728947673e-05;
const C4: f64 = -2.7557314351390663e-07;
const C5: f64 = 2.087572321298175e-09;
const C6: f64 = -1.1359647557788195e-11;

/// `(sin x_i, cos x_i)` for each lane.
#[inline(never)]
pub(crate) fn sin_cos_lanes(x: &[f64; LANES]) -> ([f64; LANES], [f64; LANES]) {
    if x.iter().any(|v| !v.is_finite() || v.abs() > LIMIT) {
        let mut s = [0.0; LANES];
        let mut c = [0.0; LANES];
        for i in 0..LANES {
            (s[i], c[i]) = x[i].sin_cos();
        }
        return (s, c);
    }
    let mut s = [0.0; LANES];
    let mut c = [0.0; LANES];
    for i in 0..LANES {
        let n = (x[i] * std::f64::consts::FRAC_2_PI).round_ties_even();
        let r = (-n).mul_add(PIO2_1, x[i]);
        let r = (-n).mul_add(PIO2_2, r);
        let r = (-n).mul_add(PIO2_3, r);
        let z = r * r;
        let sin_r = r + z * r * (S1 + z * (S2 + z * (S3 + z * (S4 + z * (S5 + z * S6)))));
        // fdlibm's split of cos: 1 - z/2 rounded, its rounding error added back.
        let w = z * z;
        let tail = z * (C1 + z * (C2 + z * C3)) + w * w * (C4 + z * (C5 + z * C6));
        let hz = 0.5 * z;
        let one_minus = 1.0 - hz;
        let cos_r = one_minus + (((1.0 - one_minus) - hz) + z * tail);
        // Quarter turns: (sin, cos) of x = r + q pi/2.
        let q = n as i64 & 3;
        let (sv, cv) = if q & 1 == 0 {
            (sin_r, cos_r)
        } else {
            (cos_r, sin_r)
        };
        s[i] = if q == 2 || q == 3 { -sv } else { sv };
        c[i] = if q == 1 || q == 2 { -cv } else { cv };
    }
    (s, c)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Distance in units in the last place, through the ordered integer view of doubles.
    fn ulps(a: f64, b: f64) -> u64 {
        let key = |v: f64| {
            let i = v.to_bits() as i64;
            if i < 0 {
                i64::MIN - i
            } else {
                i
            }
        };
        key(a).abs_diff(key(b))
    }

    fn check(x: [f64; LANES]) {
        let (s, c) = sin_cos_lanes(&x);
        for i in 0..LANES {
            let (ws, wc) = x[i].sin_cos();
            // Near a zero of the function an ulp is tiny; there compare absolutely.
            let close = |got: f64, want: f64| ulps(got, want) <= 2 || (got - want).abs() < 2e-32;
            assert!(close(s[i], ws), "sin {}: {} vs libm {}", x[i], s[i], ws);
            assert!(close(c[i], wc), "cos {}: {} vs libm {}", x[i], c[i], wc);
        }
    }

    #[test]
    fn sines_and_cosines_match_libm_within_two_ulp() {
        // A deterministic spread over the range, and angles next to multiples of pi/4.
        let mut state = 0x9e37_79b9_7f4a_7c15u64;
        let mut next = || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            state
        };
        for scale in [1e-9, 1e-3, 0.5, 3.0, 40.0, 1e3, 9e4] {
            for _ in 0..20_000 {
                let x = std::array::from_fn(|_| {
                    let u = (next() >> 11) as f64 / (1u64 << 53) as f64;
                    (2.0 * u - 1.0) * scale
                });
                check(x);
            }
        }
        for k in -2000i32..2000 {
            let m = f64::from(k) * std::f64::consts::FRAC_PI_4;
            check(std::array::from_fn(|i| {
                let ulp = f64::from_bits(m.abs().to_bits() + 1) - m.abs();
                m + (i as f64 - 4.0) * ulp.max(f64::MIN_POSITIVE)
            }));
        }
    }

    #[test]
    fn out_of_range_and_special_lanes_fall_back_to_libm() {
        let x = [0.0, -0.0, 2e5, -1e12, f64::NAN, f64::INFINITY, 1e-300, 3.0];
        let (s, c) = sin_cos_lanes(&x);
        for i in 0..LANES {
            let (ws, wc) = x[i].sin_cos();
            assert!(s[i].to_bits() == ws.to_bits() || (s[i].is_nan() && ws.is_nan()));
            assert!(c[i].to_bits() == wc.to_bits() || (c[i].is_nan() && wc.is_nan()));
        }
    }
}

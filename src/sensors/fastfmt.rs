//! Fixed-precision decimal formatting for the CSV writers: `{:.N}` at a fraction of `std`'s cost
//! (which formats the exact binary expansion through its general machinery). The value is scaled by
//! 10^N, rounded to an integer and written with the decimal point inserted; values whose scaled
//! magnitude would pass 2^53 (where the scaled double stops being exact to the unit) and non-finite
//! values go through `std`. Where the scaled product lands within its rounding error of a half unit
//! the last digit may differ from `std`'s (exact) rounding by one; the output is deterministic.

use std::fmt::Write as _;

const POW10: [f64; 13] = [
    1.0, 1e1, 1e2, 1e3, 1e4, 1e5, 1e6, 1e7, 1e8, 1e9, 1e10, 1e11, 1e12,
];

/// Appends `x` with `decimals` (≤ 12) digits after the point.
pub fn push_fixed(out: &mut Vec<u8>, x: f64, decimals: usize) {
    let d = decimals.min(12);
    let scaled = x * POW10[d];
    if !(scaled.is_finite() && scaled.abs() < 9.0e15) {
        let mut s = String::new();
        let _ = write!(s, "{x:.d$}");
        out.extend_from_slice(s.as_bytes());
        return;
    }
    // |scaled| rounded half away from zero without a libm call: below 2^53 the truncation is exact
    // and so is the fraction a − t (Sterbenz), so this is `round` to the bit.
    let a = scaled.abs();
    let t = a as u64;
    let mut v = t + u64::from(a - t as f64 >= 0.5);
    // The length first (sign, integer digits — at least one —, point, d fraction digits), so that
    // the digits go straight to their place in a fixed buffer, right to left, two per division by
    // a constant (the table holds "00" … "99"); the buffer is appended whole and the tail cut: a
    // fixed-size copy instead of a memcpy call per number.
    // −0.0 and values that round to zero keep `std`'s sign: "-0.000" for negative ones.
    let neg = x.is_sign_negative();
    let mut int_digits = 1;
    while d + int_digits < POW10_U.len() && v >= POW10_U[d + int_digits] {
        int_digits += 1;
    }
    let len = usize::from(neg) + int_digits + usize::from(d > 0) + d;
    let mut buf = [b'0'; 32];
    if neg {
        buf[0] = b'-';
    }
    let mut i = len;
    let mut k = d;
    while k >= 2 {
        let r = (v % 100) as usize * 2;
        v /= 100;
        i -= 2;
        buf[i..i + 2].copy_from_slice(&DIGIT_PAIRS[r..r + 2]);
        k -= 2;
    }
    if k == 1 {
        i -= 1;
        buf[i] = b'0' + (v % 10) as u8;
        v /= 10;
    }
    if d > 0 {
        i -= 1;
        buf[i] = b'.';
    }
    while v >= 100 {
        let r = (v % 100) as usize * 2;
        v /= 100;
        i -= 2;
        buf[i..i + 2].copy_from_slice(&DIGIT_PAIRS[r..r + 2]);
    }
    if v >= 10 {
        let r = v as usize * 2;
        i -= 2;
        buf[i..i + 2].copy_from_slice(&DIGIT_PAIRS[r..r + 2]);
    } else {
        i -= 1;
        buf[i] = b'0' + v as u8;
    }
    debug_assert_eq!(i, usize::from(neg));
    let at = out.len();
    out.extend_from_slice(&buf);
    out.truncate(at + len);
}

/// 10^k for k = 0 … 16 (the integer digits' thresholds go one past the largest scaled value,
/// 9·10^15).
const POW10_U: [u64; 17] = [
    1,
    10,
    100,
    1_000,
    10_000,
    100_000,
    1_000_000,
    10_000_000,
    100_000_000,
    1_000_000_000,
    10_000_000_000,
    100_000_000_000,
    1_000_000_000_000,
    10_000_000_000_000,
    100_000_000_000_000,
    1_000_000_000_000_000,
    10_000_000_000_000_000,
];

const DIGIT_PAIRS: &[u8; 200] = b"0001020304050607080910111213141516171819\
2021222324252627282930313233343536373839\
4041424344454647484950515253545556575859\
6061626364656667686970717273747576777879\
8081828384858687888990919293949596979899";

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn f(x: f64, d: usize) -> String {
        let mut v = Vec::new();
        push_fixed(&mut v, x, d);
        String::from_utf8(v).unwrap()
    }

    #[test]
    fn formats_like_std() {
        for (x, d) in [
            (0.0, 4),
            (-0.0, 4),
            (1.5, 0),
            (123.456, 2),
            (-0.00004, 4),
            (243258.499, 6),
            (40.0966268, 10),
            (-105.1474483, 10),
            // The largest magnitudes formatted here (scaled just below 9·10^15: 16 digits).
            (8.99e12, 3),
            (-123456.0, 10),
            (999999.9999999, 9),
            (9.5, 0),
            (0.05, 1),
            (1e300, 3),
            (f64::NAN, 3),
            (f64::INFINITY, 2),
        ] {
            assert_eq!(f(x, d), format!("{x:.d$}"), "{x} with {d}");
        }
    }

    proptest! {
        #[test]
        fn agrees_with_std_to_the_last_digit(x in -1.0e6f64..1.0e6, d in 0usize..11) {
            let ours = f(x, d);
            let std = format!("{x:.d$}");
            if ours != std {
                // Only a half-unit tie seen through the scaling's rounding may differ, by one unit
                // in the last place: compared as integers of the last place.
                let units = |s: &str| s.replace('.', "").parse::<i128>().unwrap();
                prop_assert!((units(&ours) - units(&std)).abs() <= 1, "{} vs {}", ours, std);
            }
        }
    }
}

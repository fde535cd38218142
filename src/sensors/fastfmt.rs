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
    // −0.0 and values that round to zero keep `std`'s sign: "-0.000" for negative ones.
    if x.is_sign_negative() {
        out.push(b'-');
    }
    // |scaled| rounded half away from zero without a libm call: below 2^53 the truncation is exact
    // and so is the fraction a − t (Sterbenz), so this is `round` to the bit.
    let a = scaled.abs();
    let t = a as u64;
    let v = t + u64::from(a - t as f64 >= 0.5);
    // Right to left into one buffer, two digits per division (the table holds "00" … "99"):
    // exactly d fraction digits, the point, then the integer part (at least one digit).
    let mut buf = [0u8; 32];
    let mut i = buf.len();
    let (mut int, mut frac) = (v / POW10_U[d], v % POW10_U[d]);
    let mut k = d;
    while k >= 2 {
        let r = (frac % 100) as usize * 2;
        frac /= 100;
        i -= 2;
        buf[i..i + 2].copy_from_slice(&DIGIT_PAIRS[r..r + 2]);
        k -= 2;
    }
    if k == 1 {
        i -= 1;
        buf[i] = b'0' + frac as u8;
    }
    if d > 0 {
        i -= 1;
        buf[i] = b'.';
    }
    while int >= 100 {
        let r = (int % 100) as usize * 2;
        int /= 100;
        i -= 2;
        buf[i..i + 2].copy_from_slice(&DIGIT_PAIRS[r..r + 2]);
    }
    if int >= 10 {
        let r = int as usize * 2;
        i -= 2;
        buf[i..i + 2].copy_from_slice(&DIGIT_PAIRS[r..r + 2]);
    } else {
        i -= 1;
        buf[i] = b'0' + int as u8;
    }
    out.extend_from_slice(&buf[i..]);
}

const POW10_U: [u64; 13] = [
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

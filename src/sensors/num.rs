//! Fast, exact number parsing for text protocols: a decimal with up to 19 significant digits is
//! read as an integer mantissa and a power of ten, and `m / 10^k` (both exact in f64 when m < 2^53 and
//! k ≤ 22) is one correctly rounded division — the same value `str::parse::<f64>` gives, at a
//! fraction of its cost. Anything longer or unusual falls back to the standard parser.

const POW10: [f64; 23] = [
    1e0, 1e1, 1e2, 1e3, 1e4, 1e5, 1e6, 1e7, 1e8, 1e9, 1e10, 1e11, 1e12, 1e13, 1e14, 1e15, 1e16,
    1e17, 1e18, 1e19, 1e20, 1e21, 1e22,
];

/// `[+-]digits[.digits]`; `None` for anything else (empty, two dots, letters…).
#[inline]
pub fn parse_decimal(s: &[u8]) -> Option<f64> {
    let (neg, digits) = match s.first()? {
        b'-' => (true, &s[1..]),
        b'+' => (false, &s[1..]),
        _ => (false, s),
    };
    if digits.is_empty() {
        return None;
    }
    let mut m: u64 = 0;
    let mut frac = 0usize;
    let mut seen_dot = false;
    let mut n_digits = 0usize;
    for &b in digits {
        match b {
            b'0'..=b'9' => {
                if n_digits >= 19 {
                    return slow(s);
                }
                m = m * 10 + (b - b'0') as u64;
                if m != 0 {
                    n_digits += 1;
                }
                if seen_dot {
                    frac += 1;
                }
            }
            b'.' if !seen_dot => seen_dot = true,
            _ => return None,
        }
    }
    if digits.len() == 1 && seen_dot {
        return None; // "."
    }
    if m >= 1 << 53 || frac > 22 {
        return slow(s);
    }
    let v = m as f64 / POW10[frac];
    Some(if neg { -v } else { v })
}

fn slow(s: &[u8]) -> Option<f64> {
    std::str::from_utf8(s)
        .ok()?
        .parse()
        .ok()
        .filter(|v: &f64| v.is_finite())
}

/// Unsigned decimal integer (no sign, no dot), at most 9 digits.
#[inline]
pub fn parse_u32(s: &[u8]) -> Option<u32> {
    if s.is_empty() || s.len() > 9 {
        return None;
    }
    let mut v: u32 = 0;
    for &b in s {
        if !b.is_ascii_digit() {
            return None;
        }
        v = v * 10 + (b - b'0') as u32;
    }
    Some(v)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn examples() {
        assert_eq!(parse_decimal(b"3238.9148"), Some(3238.9148));
        assert_eq!(parse_decimal(b"-24.6"), Some(-24.6));
        assert_eq!(parse_decimal(b"005.3"), Some(5.3));
        assert_eq!(parse_decimal(b"7."), Some(7.0));
        assert_eq!(parse_decimal(b".5"), Some(0.5));
        assert_eq!(parse_decimal(b"."), None);
        assert_eq!(parse_decimal(b"1.2.3"), None);
        assert_eq!(parse_decimal(b"1e3"), None);
        assert_eq!(parse_decimal(b""), None);
        assert_eq!(parse_u32(b"0133"), Some(133));
        assert_eq!(parse_u32(b"-1"), None);
    }

    proptest! {
        #[test]
        fn equals_the_standard_parser(int in 0u64..100_000_000, frac in 0u64..1_000_000_000, digits in 0usize..10, neg: bool) {
            let f = format!("{:0w$}", frac % 10u64.pow(digits as u32), w = digits);
            let s = format!("{}{}{}{}", if neg { "-" } else { "" }, int, if digits > 0 { "." } else { "" }, f);
            let want: f64 = s.parse().unwrap();
            prop_assert_eq!(parse_decimal(s.as_bytes()).unwrap().to_bits(), want.to_bits(), "{}", s);
        }
    }
}

//! Which synthetic scenes are for what: disjoint seed ranges, so a model is never scored on a
//! scene it was trained or calibrated on.
//!
//! | use | seeds |
//! |---|---|
//! | calibration (`quantize`) | [`crate::int8::build::CALIB_SEED`] `..` + [`crate::int8::build::CALIB_SCENES`] (1000..1010) |
//! | training | [`TRAIN_SEEDS`] |
//! | validation (model selection while training) | [`VAL_SEEDS`] |
//! | held-out test (`quadbev eval`) | [`TEST_SEEDS`] |
//!
//! Seeds below 1000 are the examples' and tests' (`validate --scene 1`, `scene --seed 7`).

use std::ops::Range;

use crate::{Error, Result};

/// Training scenes.
pub const TRAIN_SEEDS: Range<u64> = 100_000..1_000_000;

/// Validation scenes.
pub const VAL_SEEDS: Range<u64> = 20_000..30_000;

/// Held-out test scenes: what `quadbev eval` scores by default.
pub const TEST_SEEDS: Range<u64> = 30_000..40_000;

/// The split a seed belongs to (`"train"`, `"val"`, `"test"`), or `None` for any other seed.
pub fn split_of(seed: u64) -> Option<&'static str> {
    [
        ("train", TRAIN_SEEDS),
        ("val", VAL_SEEDS),
        ("test", TEST_SEEDS),
    ]
    .into_iter()
    .find(|(_, r)| r.contains(&seed))
    .map(|(n, _)| n)
}

/// Parses `A..B` (B exclusive) or a single seed `A`; the range must hold at least one seed.
pub fn parse_seed_range(s: &str) -> Result<Range<u64>> {
    let num = |t: &str| {
        t.trim()
            .parse::<u64>()
            .map_err(|e| Error::invalid(format!("scene range `{s}`: `{t}` is not a seed ({e})")))
    };
    let r = match s.split_once("..") {
        Some((a, b)) => num(a)?..num(b)?,
        None => {
            let a = num(s)?;
            a..a.checked_add(1)
                .ok_or_else(|| Error::invalid(format!("scene range `{s}` overflows")))?
        }
    };
    if r.is_empty() {
        return Err(Error::invalid(format!(
            "scene range `{s}` is empty (write A..B with B > A; B is exclusive)"
        )));
    }
    Ok(r)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn splits_are_disjoint_and_clear_of_calibration() {
        let calib = crate::int8::build::CALIB_SEED
            ..crate::int8::build::CALIB_SEED + crate::int8::build::CALIB_SCENES as u64;
        let all = [TRAIN_SEEDS, VAL_SEEDS, TEST_SEEDS, calib];
        for (i, a) in all.iter().enumerate() {
            for b in &all[i + 1..] {
                assert!(a.end <= b.start || b.end <= a.start, "{a:?} overlaps {b:?}");
            }
        }
        assert_eq!(split_of(30_000), Some("test"));
        assert_eq!(split_of(29_999), Some("val"));
        assert_eq!(split_of(100_000), Some("train"));
        assert_eq!(split_of(1_000), None);
    }

    #[test]
    fn seed_ranges_parse() {
        assert_eq!(parse_seed_range("30000..30004").unwrap(), 30_000..30_004);
        assert_eq!(parse_seed_range("7").unwrap(), 7..8);
        assert!(parse_seed_range("5..5").is_err());
        assert!(parse_seed_range("9..3").is_err());
        assert!(parse_seed_range("a..3").is_err());
        assert!(parse_seed_range(&u64::MAX.to_string()).is_err());
    }
}

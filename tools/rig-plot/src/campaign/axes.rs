//! The plots' ranges and ticks: pure arithmetic on the values, so that no
//! input (none, one, not a number, near f64's limits) can panic the page.

use super::plots::XAxis;

/// The x range: the points' with a margin, or a span around a single x.
pub(super) fn x_range(xs: &[f64], axis: XAxis) -> (f64, f64) {
    let (lo, hi) = min_max(xs).unwrap_or((0.0, 1.0));
    let span = hi - lo;
    if span > 0.0 {
        (lo - span * 0.06, hi + span * 0.06)
    } else {
        let pad = match axis {
            XAxis::Speed => 10.0,
            XAxis::Index => 1.0,
        };
        (lo - pad, hi + pad)
    }
}

/// From 0 to a little above the largest distance.
pub(super) fn distance_range(ys: &[f64]) -> (f64, f64) {
    match min_max(ys) {
        Some((lo, hi)) if hi > 0.0 => (lo.min(0.0), hi * 1.08),
        Some((lo, _)) if lo < 0.0 => (lo * 1.08, 0.0),
        _ => (0.0, 1.0),
    }
}

/// The values' range with `pad_pct` of its span either side (a span of a
/// single value: 5 % of it, or 1).
pub(super) fn padded_range(ys: &[f64], pad_pct: f64) -> (f64, f64) {
    let (lo, hi) = min_max(ys).unwrap_or((0.0, 1.0));
    let span = hi - lo;
    let pad = if span > 0.0 {
        span * pad_pct / 100.0
    } else if lo != 0.0 {
        lo.abs() * 0.05
    } else {
        1.0
    };
    (lo - pad, hi + pad)
}

fn min_max(vs: &[f64]) -> Option<(f64, f64)> {
    let mut it = vs.iter().copied().filter(|v| v.is_finite());
    let first = it.next()?;
    Some(it.fold((first, first), |(lo, hi), v| (lo.min(v), hi.max(v))))
}

/// The x ticks: each x the runs have when they are few (the swept speeds),
/// else round numbers.
pub(super) fn x_ticks(xs: &[f64], x0: f64, x1: f64) -> Vec<(f64, String)> {
    let mut distinct: Vec<f64> = xs.iter().copied().filter(|v| v.is_finite()).collect();
    distinct.sort_by(f64::total_cmp);
    distinct.dedup();
    if !distinct.is_empty() && distinct.len() <= 10 {
        // `{}` prints an f64 shortest: 100 for 100.0, 62.5 for 62.5.
        distinct
            .into_iter()
            .map(|v| (v, format!("{}", v + 0.0)))
            .collect()
    } else {
        nice_ticks(x0, x1)
    }
}

/// About six round ticks (1, 2, 2.5 or 5 × 10^k apart) within [lo, hi].
pub(super) fn nice_ticks(lo: f64, hi: f64) -> Vec<(f64, String)> {
    if !(lo.is_finite() && hi.is_finite() && hi > lo) {
        return Vec::new();
    }
    let raw = (hi - lo) / 6.0;
    if !(raw.is_finite() && raw > 0.0) {
        // A span beyond f64 (values near its limits): no round numbers.
        return Vec::new();
    }
    let magnitude = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 2.5, 5.0, 10.0]
        .iter()
        .map(|m| m * magnitude)
        .find(|s| *s >= raw)
        .unwrap_or(10.0 * magnitude);
    let mut decimals = (-step.log10()).ceil().max(0.0) as usize;
    if (step * 10f64.powi(decimals as i32)).fract().abs() > 1e-9 {
        decimals += 1;
    }
    let first = (lo / step).ceil();
    let mut ticks = Vec::new();
    for i in 0..50 {
        let t = (first + f64::from(i)) * step;
        if t > hi + step * 1e-9 {
            break;
        }
        // + 0.0: no `-0`.
        ticks.push((t, format!("{:.decimals$}", t + 0.0)));
    }
    ticks
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nice_ticks_are_round_and_within_the_range() {
        let labels: Vec<String> = nice_ticks(0.0, 54.0).into_iter().map(|t| t.1).collect();
        assert_eq!(labels, ["0", "10", "20", "30", "40", "50"]);
        let labels: Vec<String> = nice_ticks(97.5, 131.0).into_iter().map(|t| t.1).collect();
        assert_eq!(labels, ["100", "110", "120", "130"]);
        let labels: Vec<String> = nice_ticks(-0.2, 0.3).into_iter().map(|t| t.1).collect();
        assert_eq!(labels, ["-0.2", "-0.1", "0.0", "0.1", "0.2", "0.3"]);
    }

    #[test]
    fn no_ticks_for_an_empty_or_bad_range() {
        assert!(nice_ticks(1.0, 1.0).is_empty());
        assert!(nice_ticks(f64::NAN, 1.0).is_empty());
        assert!(nice_ticks(0.0, f64::INFINITY).is_empty());
        assert!(nice_ticks(-f64::MAX, f64::MAX).is_empty());
    }

    #[test]
    fn the_x_ticks_are_the_swept_speeds_when_few() {
        let ticks: Vec<String> = x_ticks(&[100.0, 60.0, 130.0, 60.0, 62.5], 50.0, 140.0)
            .into_iter()
            .map(|t| t.1)
            .collect();
        assert_eq!(ticks, ["60", "62.5", "100", "130"]);
    }

    #[test]
    fn a_single_value_still_gives_a_range() {
        assert_eq!(x_range(&[100.0], XAxis::Speed), (90.0, 110.0));
        assert_eq!(distance_range(&[]), (0.0, 1.0));
        assert_eq!(distance_range(&[f64::NAN]), (0.0, 1.0));
        let (lo, hi) = padded_range(&[100.0], 5.0);
        assert!(lo < 100.0 && hi > 100.0);
    }
}

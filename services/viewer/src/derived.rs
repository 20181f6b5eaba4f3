//! The signals the layout plots that no message carries: slip, and the
//! speeds in the units of the paper's figures.

/// km/h per m/s.
pub const KMH_PER_M_PER_S: f64 = 3.6;

/// The wheel's circumferential speed ωR, m/s.
pub fn wheel_circumferential_speed_m_per_s(wheel_speed_rad_per_s: f64, radius_m: f64) -> f64 {
    wheel_speed_rad_per_s * radius_m
}

/// Longitudinal slip λ = 1 − ωR/v of a braked wheel, v the drum's surface
/// speed (the vehicle's speed on the rig). NaN below `min_speed_m_per_s`:
/// the ratio then divides by almost nothing, and a NaN leaves a gap in a
/// plot where a 0 would draw a line that says "rolling freely".
pub fn slip(
    drum_speed_m_per_s: f64,
    wheel_speed_rad_per_s: f64,
    radius_m: f64,
    min_speed_m_per_s: f64,
) -> f64 {
    if drum_speed_m_per_s.is_nan() || drum_speed_m_per_s.abs() < min_speed_m_per_s {
        return f64::NAN;
    }
    1.0 - wheel_circumferential_speed_m_per_s(wheel_speed_rad_per_s, radius_m) / drum_speed_m_per_s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn slip_is_one_minus_the_wheels_circumferential_speed_over_the_drums() {
        // 100 km/h = 27.777... m/s; the wheel at 80 rad/s on 0.31 m rolls
        // at 24.8 m/s: slip = 1 - 24.8 / 27.7778 = 0.10720 (by hand).
        let lambda = slip(100.0 / 3.6, 80.0, 0.31, 1.0);
        assert!((lambda - 0.107_20).abs() < 1e-5, "{lambda}");
        assert_eq!(slip(20.0, 0.0, 0.31, 1.0), 1.0, "a locked wheel");
        assert_eq!(slip(10.0, 10.0 / 0.31, 0.31, 1.0), 0.0, "rolling freely");
    }

    #[test]
    fn slip_is_nan_below_the_minimum_speed_and_for_a_nan_speed() {
        assert!(slip(0.99, 0.0, 0.31, 1.0).is_nan());
        assert!(slip(0.0, 0.0, 0.31, 1.0).is_nan());
        assert!(slip(f64::NAN, 3.0, 0.31, 1.0).is_nan());
        assert!(
            !slip(1.0, 0.0, 0.31, 1.0).is_nan(),
            "at the limit it counts"
        );
    }

    #[test]
    fn the_wheels_circumferential_speed_is_omega_times_the_radius() {
        assert_eq!(wheel_circumferential_speed_m_per_s(50.0, 0.3), 15.0);
        assert_eq!(10.0 * KMH_PER_M_PER_S, 36.0);
    }
}
